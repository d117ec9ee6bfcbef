//! Opening the zenoh session of a graph's process (a launcher listens, a node connects).
use graph::{Graph, ZenohMode};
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
