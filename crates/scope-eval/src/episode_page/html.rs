//! HTML text for the episode pages: escaping (so no tag, entity or URL can come from a prompt
//! or an answer), base64 for `data:` URLs, and the marks for images that cannot be shown.

use std::fmt::Write as _;

pub(super) fn missing(out: &mut String, hash: &str) {
    let _ = write!(
        out,
        "<em class=\"missing\" data-hash=\"{}\">image not stored</em>",
        attr(hash)
    );
}

pub(super) fn bad_type(out: &mut String, hash: &str) {
    let _ = write!(
        out,
        "<em class=\"missing\" data-hash=\"{}\">image stored with an unexpected type, not shown</em>",
        attr(hash)
    );
}

/// `image/<subtype>` with a plain subtype: safe inside a `data:` URL in an attribute.
pub(super) fn safe_mime(mime: &str) -> bool {
    mime.strip_prefix("image/").is_some_and(|s| {
        !s.is_empty()
            && s.bytes()
                .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'.' | b'+' | b'-'))
    })
}

/// The first 12 characters of a hash (all of it when shorter).
pub(super) fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

/// Appends `s` escaped for HTML text or a quoted attribute value: `& < > " '`, a CR (which
/// HTML would turn into a line feed), other control characters but tab and line feed, and a
/// colon before a slash (so no `http://` appears in the page).
pub(super) fn escape_into(out: &mut String, s: &str) {
    let mut chars = s.chars().peekable();
    while let Some(c) = chars.next() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            ':' if chars.peek() == Some(&'/') => out.push_str("&#58;"),
            '\n' | '\t' => out.push(c),
            c if c.is_control() => {
                let _ = write!(out, "&#{};", u32::from(c));
            }
            c => out.push(c),
        }
    }
}

/// `s` escaped ([`escape_into`]).
pub(super) fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 8);
    escape_into(&mut out, s);
    out
}

/// `s` escaped for a quoted attribute value (the same escaping as text).
pub(super) fn attr(s: &str) -> String {
    esc(s)
}

/// Appends the standard base64 (with padding) of `data`.
pub(super) fn base64_into(out: &mut String, data: &[u8]) {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.encode_string(data, out);
}
