//! [`BridgeOptions`]: where a bridge lives (service prefix, iceoryx2 root and prefix) and how long to wait for it.

use super::*;

/// Where the bridge lives and how long to wait for it.
#[derive(Clone, Debug, PartialEq)]
pub struct BridgeOptions {
    /// iceoryx2 root path (`None`: iceoryx2's default `/tmp/iceoryx2/`); must match the bridge's.
    pub iceoryx2_root: Option<PathBuf>,
    /// iceoryx2 global file prefix (`None`: iceoryx2's default `iox2_`); must match the bridge's.
    pub iceoryx2_prefix: Option<String>,
    /// Longest wait for the services and the server port to appear.
    pub connect_timeout: Duration,
    /// Longest wait for one reply.
    pub request_timeout: Duration,
}

impl Default for BridgeOptions {
    fn default() -> Self {
        Self {
            iceoryx2_root: None,
            iceoryx2_prefix: None,
            connect_timeout: Duration::from_secs(30),
            request_timeout: Duration::from_secs(120),
        }
    }
}

impl BridgeOptions {
    /// iceoryx2's default configuration with the root path and global prefix replaced.
    ///
    /// # Errors
    /// [`BridgeError::Iceoryx2`] when iceoryx2 does not accept the path or the prefix.
    pub fn iceoryx2_config(&self) -> Result<Config, BridgeError> {
        let mut config = Config::default();
        let bad = |what: &str, detail: String| BridgeError::Iceoryx2 {
            prefix: String::new(),
            what: what.to_owned(),
            detail,
        };
        if let Some(root) = &self.iceoryx2_root {
            let mut s = root.to_string_lossy().into_owned();
            if !s.ends_with('/') {
                s.push('/');
            }
            let path = IoxPath::new(s.as_bytes())
                .map_err(|e| bad("accept the root path", format!("{s:?}: {e:?}")))?;
            config.global.set_root_path(&path);
        }
        if let Some(prefix) = &self.iceoryx2_prefix {
            config.global.prefix = FileName::new(prefix.as_bytes())
                .map_err(|e| bad("accept the file prefix", format!("{prefix:?}: {e:?}")))?;
        }
        Ok(config)
    }
}
