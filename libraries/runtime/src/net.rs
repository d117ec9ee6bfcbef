//! Opening the zenoh session of a graph's process (a launcher listens, a node connects).
use crate::secure::Transport;
use graph::{endpoint_host_port as host_port, is_loopback_endpoint, Graph, ZenohMode};
use std::net::{IpAddr, ToSocketAddrs, UdpSocket};
use zenoh::qos::CongestionControl;
use zenoh::Wait;

/// How long a silent link lives, in ms.
pub const LEASE_MS: u64 = 1000;

/// How long a live publisher waits for room on a full link, µs: a reader briefly behind (a
/// burst) loses nothing; samples older than this are worth little to a 100 Hz control loop.
const DROP_WAIT_US: u64 = 10_000;

/// What a publisher does when a link's queue is full. A lockstep replay must lose nothing, so
/// it waits for the slow peer. A live graph must not: a linked peer that stops reading (a
/// hung process, or a hostile one holding a valid certificate) would stall the producer and,
/// after zenoh's block timeout, close its links to everyone. Live control values are only
/// worth their newest sample, so the full link loses the sample and the others get it.
pub fn congestion(lockstep: bool) -> CongestionControl {
    if lockstep {
        CongestionControl::Block
    } else {
        CongestionControl::Drop
    }
}

/// Whether a publisher's samples skip zenoh's batching. Live, each sample leaves at once (a
/// control loop wants the latency). A lockstep replay wants throughput: an epoch is a burst of
/// samples, barriers and an acknowledgement, which zenoh then sends in one batch instead of
/// one QUIC packet each (a batch leaves as soon as no more samples come, so nothing waits for
/// a timer).
pub fn express(lockstep: bool) -> bool {
    !lockstep
}

/// Why a zenoh session could not be opened.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("cannot open a zenoh session ({what}): {source}")]
    Open { what: String, source: zenoh::Error },
    #[error("cannot secure the zenoh session: {0}")]
    Secure(#[from] security::ConfigError),
}

/// Who opens the session: the launcher listens on the graph's endpoints; everyone else
/// connects to them and listens on an ephemeral port so peers can link directly.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Launcher,
    Peer,
}

/// Whether `ip` is an address of this computer: only those can be bound.
fn is_local_address(ip: IpAddr) -> bool {
    ip.is_loopback() || ip.is_unspecified() || UdpSocket::bind((ip, 0)).is_ok()
}

/// Whether a `connect` endpoint names this computer's own launcher: a port the graph listens
/// on, at an address of this computer. On the robot one graph file serves both machines, so
/// the PC's `connect` (the PC, as the Pi reaches it) names the PC itself.
fn is_own_endpoint(endpoint: &str, listen_ports: &[u16]) -> bool {
    let Some((host, port)) = host_port(endpoint) else {
        return false;
    };
    listen_ports.contains(&port)
        && (host, port)
            .to_socket_addrs()
            .is_ok_and(|mut addrs| addrs.any(|a| is_local_address(a.ip())))
}

/// A node reaches its own launcher's wildcard listener on loopback.
fn reachable(endpoint: &str) -> String {
    endpoint
        .replacen("/0.0.0.0:", "/127.0.0.1:", 1)
        .replacen("/[::]:", "/[::1]:", 1)
}

/// The endpoints a session of `role` listens on and connects to.
fn endpoints(graph: &Graph, role: Role, transport: &Transport) -> (Vec<String>, Vec<String>) {
    let z = &graph.zenoh;
    let listen_ports: Vec<u16> = z
        .listen
        .iter()
        .filter_map(|e| host_port(e).map(|(_, p)| p))
        .collect();
    let others: Vec<String> = z
        .connect
        .iter()
        .filter(|e| !is_own_endpoint(e, &listen_ports))
        .cloned()
        .collect();
    match role {
        Role::Launcher => (z.listen.clone(), others),
        Role::Peer => {
            let host = if z.endpoints().all(|e| is_loopback_endpoint(e)) {
                "127.0.0.1"
            } else {
                "0.0.0.0"
            };
            let any = format!("{}/{host}:0", transport.protocol());
            let mut connect: Vec<String> = z.listen.iter().map(|e| reachable(e)).collect();
            connect.extend(others);
            (vec![any], connect)
        }
    }
}

/// Opens a session configured from the graph's `zenoh` settings, with `transport`'s identity
/// and policy.
pub fn open(
    graph: &Graph,
    role: Role,
    extra_connect: &[String],
    transport: &Transport,
) -> Result<zenoh::Session, SessionError> {
    let (listen, mut connect) = endpoints(graph, role, transport);
    connect.extend(extra_connect.iter().cloned());
    let mode = match graph.zenoh.mode {
        ZenohMode::Peer => "peer",
        ZenohMode::Client => "client",
    };
    let mut config = zenoh::Config::default();
    let set = |c: &mut zenoh::Config, k: &str, v: String| {
        c.insert_json5(k, &v).map_err(|source| SessionError::Open {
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
        graph.zenoh.multicast_scouting.to_string(),
    )?;
    set(&mut config, "scouting/gossip/enabled", "true".into())?;
    // Peers retry the launcher's endpoint instead of failing when it is not up yet.
    set(&mut config, "connect/exit_on_failure", "false".into())?;
    set(&mut config, "connect/timeout_ms", "-1".into())?;
    // A QUIC link to a killed process is not reset as a TCP one is: it ends when the lease
    // runs out. One second (keep-alives every 250 ms) notices a vanished peer, and the
    // liveliness of its nodes, within about a second instead of zenoh's default ten.
    set(&mut config, "transport/link/tx/lease", LEASE_MS.to_string())?;
    set(&mut config, "transport/link/tx/keep_alive", "4".into())?;
    // A live publisher (see `congestion`) waits this long for room on a full link before it
    // drops; after one such wait zenoh marks the link congested and drops at once until it
    // drains, so a peer that stopped reading costs its producer one wait, not one per sample.
    set(
        &mut config,
        "transport/link/tx/queue/congestion_control/drop/wait_before_drop",
        DROP_WAIT_US.to_string(),
    )?;
    if let Transport::Authenticated { identity, policy } = transport {
        security::secure(&mut config, identity, policy)?;
    }
    zenoh::open(config)
        .wait()
        .map_err(|source| SessionError::Open {
            what: format!(
                "mode {mode}, listen {listen:?}, connect {connect:?}, {}",
                transport.protocol()
            ),
            source,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_connect_endpoint_of_this_computer_at_a_listened_port_is_its_own() {
        assert!(is_own_endpoint("quic/127.0.0.1:7447", &[7447]));
        assert!(is_own_endpoint("quic/localhost:7447", &[7447]));
        assert!(!is_own_endpoint("quic/127.0.0.1:7448", &[7447]));
        // TEST-NET-1 is never an address of this computer.
        assert!(!is_own_endpoint("quic/192.0.2.1:7447", &[7447]));
        assert_eq!(graph::SECURE_LINK, security::PROTOCOL);
        assert_eq!(reachable("quic/0.0.0.0:7447"), "quic/127.0.0.1:7447");
    }
}
