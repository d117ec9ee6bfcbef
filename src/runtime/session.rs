//! Opening zenoh sessions for a graph, and the graph's control keys.
use crate::graph::{Graph, ZenohMode};
use zenoh::Wait;

/// Why a zenoh session could not be opened.
#[derive(Debug, thiserror::Error)]
#[error("cannot open a zenoh session ({what}): {source}")]
pub struct SessionError {
    what: String,
    source: zenoh::Error,
}

/// Who opens the session: the launcher listens on the graph's endpoints; everyone else
/// connects to them and listens on an ephemeral port so peers can link directly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Launcher,
    Peer,
}

/// Opens a session configured from the graph's `zenoh` settings.
pub fn open(
    graph: &Graph,
    role: Role,
    extra_connect: &[String],
) -> Result<zenoh::Session, SessionError> {
    let z = &graph.zenoh;
    let (listen, mut connect) = match role {
        Role::Launcher => (z.listen.clone(), z.connect.clone()),
        Role::Peer => {
            let loopback =
                z.listen.iter().chain(&z.connect).all(|e| {
                    e.contains("127.0.0.1") || e.contains("localhost") || e.contains("[::1]")
                });
            let any = if loopback {
                "tcp/127.0.0.1:0"
            } else {
                "tcp/0.0.0.0:0"
            };
            let mut c = z.listen.clone();
            c.extend(z.connect.iter().cloned());
            (vec![any.to_string()], c)
        }
    };
    connect.extend(extra_connect.iter().cloned());
    let mode = match z.mode {
        ZenohMode::Peer => "peer",
        ZenohMode::Client => "client",
    };
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|source| SessionError {
            what: format!("setting {k} = {v}"),
            source,
        })
    };
    set(&mut config, "mode", format!("\"{mode}\""))?;
    set(
        &mut config,
        "listen/endpoints",
        serde_json::to_string(&listen).unwrap_or_default(),
    )?;
    set(
        &mut config,
        "connect/endpoints",
        serde_json::to_string(&connect).unwrap_or_default(),
    )?;
    set(
        &mut config,
        "scouting/multicast/enabled",
        z.multicast_scouting.to_string(),
    )?;
    set(&mut config, "scouting/gossip/enabled", "true".into())?;
    // Peers retry the launcher's endpoint instead of failing when it is not up yet.
    set(&mut config, "connect/exit_on_failure", "false".into())?;
    set(&mut config, "connect/timeout_ms", "-1".into())?;
    zenoh::open(config).wait().map_err(|source| SessionError {
        what: format!("mode {mode}, listen {listen:?}, connect {connect:?}"),
        source,
    })
}

/// Keys of the graph that carry no data: status, liveliness, flow control.
pub mod keys {
    use crate::graph::Graph;

    /// Liveliness token of one node instance.
    pub fn live(g: &Graph, node: &str, instance: u64) -> String {
        format!("{}/{node}/_live/{instance:016x}", g.prefix())
    }
    /// All liveliness tokens of the graph.
    pub fn live_all(g: &Graph) -> String {
        format!("{}/*/_live/*", g.prefix())
    }
    /// The status queryable of one node instance.
    pub fn status(g: &Graph, node: &str, instance: u64) -> String {
        format!("{}/{node}/_status/{instance:016x}", g.prefix())
    }
    pub fn status_all(g: &Graph) -> String {
        format!("{}/*/_status/*", g.prefix())
    }
    /// Lockstep acknowledgements of one node (replay flow control).
    pub fn ack(g: &Graph, node: &str) -> String {
        format!("{}/{node}/_ack", g.prefix())
    }
    pub fn ack_all(g: &Graph) -> String {
        format!("{}/*/_ack", g.prefix())
    }
    /// Simulated or recorded graph time.
    pub fn clock(g: &Graph) -> String {
        format!("{}/_clock", g.prefix())
    }
    /// Splits `dressflow/<graph>/<node>/_live/<instance>` into (node, instance).
    pub fn parse_live(key: &str) -> Option<(String, u64)> {
        let mut parts = key.rsplitn(3, '/');
        let inst = u64::from_str_radix(parts.next()?, 16).ok()?;
        if parts.next()? != "_live" {
            return None;
        }
        let node = parts.next()?.rsplit('/').next()?.to_string();
        Some((node, inst))
    }
    /// Data keys end in a port name; control keys have a chunk starting with `_`.
    pub fn is_data_key(key: &str) -> bool {
        !key.split('/').any(|c| c.starts_with('_'))
    }
}

#[cfg(test)]
mod tests {
    use super::keys;

    #[test]
    fn live_keys_parse() {
        assert_eq!(
            keys::parse_live("dressflow/g/safety-gate/_live/00000000000000ff"),
            Some(("safety-gate".into(), 255))
        );
        assert!(keys::is_data_key("dressflow/g/a/out"));
        assert!(!keys::is_data_key("dressflow/g/a/_status/1"));
        assert!(!keys::is_data_key("dressflow/g/_clock"));
    }
}
