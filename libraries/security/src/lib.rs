//! Security of a dressflow graph on zenoh: a certificate authority per graph and one
//! certificate per node, launcher and console (mutual TLS), and an access policy derived from
//! the graph so that each key is put only by its producer and read only by its consumers.
//!
//! Certificate common names, which are also the policy's subjects:
//! - a node: its id (`safety-gate`);
//! - a machine's launcher: `launcher@<machine>` (`@` is not allowed in node ids);
//! - the console person: `operator` (reserved as a node id).
//!
//! None contains a dot, so no publicly trusted certificate (whose CN is a DNS name or an IP
//! address) can carry one; this matters because zenoh's TLS connector also trusts WebPKI roots.

pub mod access;
pub mod keys;
pub mod policy;
#[cfg(test)]
mod testing;
pub mod tls;

pub use access::{AccessError, GraphAccess, LauncherPut, NodeAccess, Port, Principal};
pub use keys::{ensure_keys, init_keys, Identity, KeyError, KeyStore};
pub use policy::{policy, policy_json5_pretty};
pub use tls::{secure, tls_config, ConfigError, PROTOCOL};
