//! The certificate and key files a zenoh config names, checked before zenoh reads them: zenoh's
//! own error ("Invalid TLS private key file: No such file or directory") does not say which file.

use std::path::Path;

use anyhow::{bail, Result};

/// The TLS settings that hold a file path (deploy/zenoh/make-config.py writes all of them).
pub const PATH_KEYS: [&str; 5] =
    ["root_ca_certificate", "listen_certificate", "listen_private_key", "connect_certificate", "connect_private_key"];

/// Fails, naming the setting and the file, when a TLS file the config names is not a readable file.
pub fn check(config: &zenoh::Config) -> Result<()> {
    for key in PATH_KEYS {
        let setting = format!("transport/link/tls/{key}");
        let Ok(value) = config.get_json(&setting) else { continue };
        let Ok(Some(file)) = serde_json::from_str::<Option<String>>(&value) else { continue };
        if let Err(e) = std::fs::File::open(Path::new(&file)) {
            bail!("zenoh config {setting}: cannot read {file}: {e}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_certificate_is_named() {
        let mut config = zenoh::Config::default();
        config.insert_json5("transport/link/tls/connect_certificate", r#""/nonexistent/a0.pem""#).unwrap();
        let err = check(&config).unwrap_err().to_string();
        assert!(err.contains("/nonexistent/a0.pem") && err.contains("connect_certificate"), "{err}");
        assert!(check(&zenoh::Config::default()).is_ok(), "no TLS files named: nothing to check");
    }
}
