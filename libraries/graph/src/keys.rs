//! Every zenoh key of a graph, built in this one place: data keys
//! `dressflow/<graph>/<node>/<output>` and the control keys (status, liveliness, flow control,
//! clock, launchers), whose chunk starting with `_` keeps them apart from data.
use crate::Graph;

/// `dressflow/<graph>`: the prefix of every key of a graph.
pub fn prefix(graph: &str) -> String {
    format!("dressflow/{graph}")
}

/// `dressflow/<graph>/<node>/<output>`.
pub fn data(graph: &str, node: &str, output: &str) -> String {
    format!("{}/{node}/{output}", prefix(graph))
}

/// Every key of the graph: what a `records_all` node subscribes to (control keys filtered
/// by [`is_data_key`]).
pub fn all(g: &Graph) -> String {
    format!("{}/**", g.prefix())
}

/// A key given relative to the graph (`safety-gate/status`, `external/control`) made absolute;
/// an absolute `dressflow/...` key is kept.
pub fn absolute(g: &Graph, key: &str) -> String {
    if key.starts_with("dressflow/") {
        key.to_string()
    } else {
        format!("{}/{key}", g.prefix())
    }
}

/// The swap queryable of the launcher called `name` (its machine, or `local`; `*`: every
/// launcher).
pub fn launcher_swap(g: &Graph, name: &str) -> String {
    format!("{}/_launcher/{name}/swap", g.prefix())
}

/// The swap queryables of every launcher.
pub fn launcher_swap_all(g: &Graph) -> String {
    launcher_swap(g, "*")
}

/// Liveliness token of one node instance.
pub fn live(g: &Graph, node: &str, instance: u64) -> String {
    format!("{}/{node}/_live/{instance:016x}", g.prefix())
}

/// Liveliness tokens of every instance of one node (`*`: of every node).
pub fn live_of(g: &Graph, node: &str) -> String {
    format!("{}/{node}/_live/*", g.prefix())
}

/// All liveliness tokens of the graph.
pub fn live_all(g: &Graph) -> String {
    live_of(g, "*")
}

/// The status queryable of one node instance.
pub fn status(g: &Graph, node: &str, instance: u64) -> String {
    format!("{}/{node}/_status/{instance:016x}", g.prefix())
}

/// The status queryables of every instance of one node (`*`: of every node) of the graph
/// called `graph`.
pub fn status_of(graph: &str, node: &str) -> String {
    format!("{}/{node}/_status/*", prefix(graph))
}

/// Lockstep acknowledgements of one node (replay flow control).
pub fn ack(g: &Graph, node: &str) -> String {
    format!("{}/{node}{ACK_SUFFIX}", g.prefix())
}

/// How every acknowledgement key ends.
pub const ACK_SUFFIX: &str = "/_ack";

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

/// The clock of the launcher of `machine` (`*`: every launcher): a queryable answering its
/// wall time, and the key on which it tells its own nodes the other machines' clock offsets.
pub fn launcher_clock(g: &Graph, machine: &str) -> String {
    format!("{}/_launcher/{machine}/clock", g.prefix())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn live_keys_parse() {
        assert_eq!(
            parse_live("dressflow/g/safety-gate/_live/00000000000000ff"),
            Some(("safety-gate".into(), 255))
        );
        assert!(is_data_key("dressflow/g/a/out"));
        assert!(!is_data_key("dressflow/g/a/_status/1"));
        assert!(!is_data_key("dressflow/g/_clock"));
    }
}
