//! zenoh session settings: QUIC links only (TLS 1.3), with a certificate from the graph's CA on
//! both ends, and the graph's access policy.
//!
//! Why QUIC and not zenoh's `tls/` link: zenoh-link-tls 1.10 reads and writes one rustls
//! connection from two tasks at once through an `UnsafeCell` (zenoh issue #2557), which rustls
//! does not support; a dressflow session on it aborted within seconds (`memory allocation of
//! 139861449761984 bytes failed` in `rustls::Error::clone`) or lost links. The QUIC link takes
//! the same `transport/link/tls` settings and gives the policy the same certificate CN.
//!
//! What is checked on a link: the listener accepts only clients whose certificate chains to the
//! graph CA (`enable_mtls`); the connector accepts a server certificate chaining to the graph CA
//! (zenoh also trusts the public WebPKI roots here, which cannot issue our dot-less CNs). Host
//! names are not checked (`verify_name_on_connect: false`): gossip hands peers IP locators that
//! are unknown when the keys are made, and the identity the policy relies on is the CN, whatever
//! address it answers on.

use serde_json::{json, Value};

use crate::keys::Identity;

/// The zenoh link protocol of secured sessions.
pub const PROTOCOL: &str = "quic";

/// A path or policy zenoh's config refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error(
        "{0} is not valid UTF-8, which zenoh's config needs: move the keys folder to a UTF-8 path"
    )]
    NonUtf8Path(std::path::PathBuf),
    #[error(
        "zenoh refused `{key}`: {reason}; this is a dressflow bug, please report it with the graph"
    )]
    Rejected { key: &'static str, reason: String },
}

fn utf8(path: &std::path::Path) -> Result<&str, ConfigError> {
    path.to_str()
        .ok_or_else(|| ConfigError::NonUtf8Path(path.to_path_buf()))
}

/// The value of `transport/link/tls` for a session presenting `identity` when it listens and
/// when it connects.
pub fn tls_config(identity: &Identity) -> Result<Value, ConfigError> {
    let ca = utf8(&identity.ca_certificate)?;
    let cert = utf8(&identity.certificate)?;
    let key = utf8(&identity.private_key)?;
    Ok(json!({
        "root_ca_certificate": ca,
        "listen_private_key": key,
        "listen_certificate": cert,
        "connect_private_key": key,
        "connect_certificate": cert,
        "enable_mtls": true,
        "verify_name_on_connect": false,
        "close_link_on_expiration": true,
    }))
}

/// Makes `config` speak TLS only (plain `tcp/` endpoints are refused), present `identity`, and
/// enforce `policy` (from [`crate::policy()`]). Endpoints must be `quic/<host>:<port>`.
pub fn secure(
    config: &mut zenoh::Config,
    identity: &Identity,
    policy: &Value,
) -> Result<(), ConfigError> {
    let tls = tls_config(identity)?;
    for (key, value) in [
        ("transport/link/tls", tls.to_string()),
        ("transport/link/protocols", json!([PROTOCOL]).to_string()),
        ("access_control", policy.to_string()),
    ] {
        config
            .insert_json5(key, &value)
            .map_err(|e| ConfigError::Rejected {
                key,
                reason: e.to_string(),
            })?;
    }
    Ok(())
}
