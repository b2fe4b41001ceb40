//! The daemon's access rules: a non-loopback bind requires a bearer token; when a token is set,
//! every request but `/healthz` must carry it (`Authorization: Bearer …`, or `access_token=` in
//! the query for the dashboard page a browser opens); run ids in paths are checked so no route
//! can be walked outside its data.

use actix_web::http::header::HeaderMap;

/// Checks the bind policy: an address that is not loopback needs a non-empty token.
///
/// # Errors
/// [`crate::ServeError::TokenRequired`] naming the variable.
pub fn check_bind(
    addr: &std::net::SocketAddr,
    token: Option<&str>,
    token_env: &str,
) -> Result<(), crate::ServeError> {
    if addr.ip().is_loopback() || token.is_some_and(|t| !t.is_empty()) {
        Ok(())
    } else {
        Err(crate::ServeError::TokenRequired {
            bind: addr.to_string(),
            env: token_env.to_owned(),
        })
    }
}

/// Compares in time independent of where the strings differ.
fn same(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Whether a request carries `token` (header first, then the `access_token` query parameter).
pub fn authorized(headers: &HeaderMap, query: &str, token: &str) -> bool {
    let header = headers
        .get(actix_web::http::header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    if let Some(h) = header {
        return same(h.trim().as_bytes(), token.as_bytes());
    }
    query_token(query).is_some_and(|v| same(v.as_bytes(), token.as_bytes()))
}

/// The `access_token` parameter of a query string, if present.
pub fn query_token(query: &str) -> Option<&str> {
    query
        .split('&')
        .filter_map(|kv| kv.split_once('='))
        .find(|(k, _)| *k == "access_token")
        .map(|(_, v)| v)
}

/// Whether `id` is a well-formed run id: 1–128 characters of `[A-Za-z0-9_-]` (so never a path).
pub fn valid_run_id(id: &str) -> bool {
    (1..=128).contains(&id.len())
        && id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

#[cfg(test)]
mod tests {
    use super::*;
    use actix_web::http::header::{AUTHORIZATION, HeaderValue};

    #[test]
    fn loopback_binds_need_no_token_others_do() {
        let lo: std::net::SocketAddr = "127.0.0.1:1".parse().unwrap();
        let any: std::net::SocketAddr = "0.0.0.0:1".parse().unwrap();
        let v6: std::net::SocketAddr = "[::1]:1".parse().unwrap();
        assert!(check_bind(&lo, None, "T").is_ok());
        assert!(check_bind(&v6, None, "T").is_ok());
        let e = check_bind(&any, None, "SCOPE_X").unwrap_err().to_string();
        assert!(e.contains("SCOPE_X") && e.contains("0.0.0.0:1"), "{e}");
        assert!(check_bind(&any, Some(""), "T").is_err());
        assert!(check_bind(&any, Some("s3cret"), "T").is_ok());
    }

    #[test]
    fn tokens_are_checked_exactly() {
        let mut h = HeaderMap::new();
        assert!(!authorized(&h, "", "abc"));
        assert!(authorized(&h, "x=1&access_token=abc", "abc"));
        assert!(!authorized(&h, "access_token=abcd", "abc"));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Bearer abc"));
        assert!(authorized(&h, "", "abc"));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Bearer abd"));
        assert!(!authorized(&h, "access_token=abc", "abc"));
        h.insert(AUTHORIZATION, HeaderValue::from_static("Basic abc"));
        assert!(authorized(&h, "access_token=abc", "abc"));
    }

    #[test]
    fn run_ids_cannot_be_paths() {
        assert!(valid_run_id("scope-goat-s0-1797096923283-0"));
        for bad in [
            "",
            "..",
            "a/b",
            "a\\b",
            "a.b",
            "%2e%2e",
            &"x".repeat(129),
            "a b",
        ] {
            assert!(!valid_run_id(bad), "{bad}");
        }
    }
}
