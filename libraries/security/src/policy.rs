//! zenoh `access_control` derived from the graph: each key may be put only by its producer and
//! received only by its declared readers.
//!
//! How zenoh 1.10 applies it (read in `zenoh/src/net/routing/interceptor/access_control.rs`,
//! `AclEnforcer::new_transport_unicast`, and `authorization.rs`, `policy_decision_point`): each
//! unicast transport gets one ingress and one egress interceptor, both keyed by the subjects that
//! match the *remote* peer's authentication (its TLS certificate CN from
//! `transport.get_auth_ids()`). So on a session, an ingress rule for subject X says what X may
//! send to us, and an egress rule for X says what we may send to X. A message from S to R passes
//! when S's egress rule for R and R's ingress rule for S both allow it. Every session gets the
//! same policy, so rules are written per principal as "X may send" (ingress) and "X may
//! receive" (egress); a peer that drops the policy from its own config can still only reach the
//! others' ingress. A rule allows a message only if one of its key expressions *includes* the
//! message's key expression, so wildcard subscriptions and queries need wildcard rules.

use std::collections::{BTreeMap, BTreeSet};

use serde_json::{json, Value};

use crate::access::{AccessError, GraphAccess, Principal, EXTERNAL};

/// zenoh ACL message kinds, in zenoh's config spelling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Message {
    Put,
    DeclareSubscriber,
    Query,
    DeclareQueryable,
    Reply,
    LivelinessToken,
    DeclareLivelinessSubscriber,
    LivelinessQuery,
}

impl Message {
    fn name(self) -> &'static str {
        match self {
            Message::Put => "put",
            Message::DeclareSubscriber => "declare_subscriber",
            Message::Query => "query",
            Message::DeclareQueryable => "declare_queryable",
            Message::Reply => "reply",
            Message::LivelinessToken => "liveliness_token",
            Message::DeclareLivelinessSubscriber => "declare_liveliness_subscriber",
            Message::LivelinessQuery => "liveliness_query",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Flow {
    /// Messages the subject sends to us.
    Ingress,
    /// Messages we send to the subject.
    Egress,
}

/// Allowed keys per (principal, flow, message).
#[derive(Default)]
struct Grants(BTreeMap<(Principal, Flow, Message), BTreeSet<String>>);

impl Grants {
    /// `senders` may send `message` on `key`, `receivers` may be sent it.
    fn allow(
        &mut self,
        message: Message,
        key: &str,
        senders: &[Principal],
        receivers: &[Principal],
    ) {
        for (flow, who) in [(Flow::Ingress, senders), (Flow::Egress, receivers)] {
            for p in who {
                self.0
                    .entry((p.clone(), flow, message))
                    .or_default()
                    .insert(key.to_string());
            }
        }
    }
}

fn union(parts: &[&[Principal]]) -> Vec<Principal> {
    let set: BTreeSet<Principal> = parts.iter().flat_map(|p| p.iter().cloned()).collect();
    set.into_iter().collect()
}

fn grants(access: &GraphAccess) -> Grants {
    use Message::*;
    let p = access.prefix();
    let nodes: Vec<Principal> = access
        .nodes
        .iter()
        .map(|n| Principal::Node(n.id.clone()))
        .collect();
    let launchers: Vec<Principal> = access
        .machines()
        .into_iter()
        .map(Principal::Launcher)
        .collect();
    let operator = [Principal::Operator];
    let recorders: Vec<Principal> = access
        .nodes
        .iter()
        .filter(|n| n.records_all)
        .map(|n| Principal::Node(n.id.clone()))
        .collect();
    let monitors = union(&[&launchers, &recorders]);
    let everyone = access.principals();
    let watchers = union(&[&launchers, &operator]);
    let consumers = |node: &str, output: &str| -> Vec<Principal> {
        access
            .nodes
            .iter()
            .filter(|n| {
                n.inputs
                    .iter()
                    .any(|i| i.node == node && i.output == output)
            })
            .map(|n| Principal::Node(n.id.clone()))
            .collect()
    };
    let mut g = Grants::default();

    // Data: put only by the producer (and replaying launchers), to its readers.
    for n in &access.nodes {
        for o in &n.outputs {
            let key = format!("{p}/{}/{o}", n.id);
            let mut putters = vec![Principal::Node(n.id.clone())];
            putters.extend(
                access
                    .launcher_puts
                    .iter()
                    .filter(|lp| lp.ports.iter().any(|x| x.node == n.id && &x.output == o))
                    .map(|lp| Principal::Launcher(lp.machine.clone())),
            );
            let readers = union(&[&consumers(&n.id, o), &monitors, &operator]);
            g.allow(Put, &key, &putters, &readers);
            g.allow(DeclareSubscriber, &key, &readers, &putters);
        }
    }
    // External inputs: put by the operator; each declared one read by its consumers.
    let external = format!("{p}/{EXTERNAL}/*");
    let external_readers = union(&[&monitors, &operator]);
    g.allow(Put, &external, &operator, &external_readers);
    g.allow(DeclareSubscriber, &external, &external_readers, &operator);
    let names: BTreeSet<&str> = access
        .nodes
        .iter()
        .flat_map(|n| &n.inputs)
        .filter(|i| i.node == EXTERNAL)
        .map(|i| i.output.as_str())
        .collect();
    for name in names {
        let key = format!("{p}/{EXTERNAL}/{name}");
        let readers = consumers(EXTERNAL, name);
        g.allow(Put, &key, &[], &readers);
        g.allow(DeclareSubscriber, &key, &readers, &operator);
    }
    // The recorder's and the launchers' `<prefix>/**` monitor subscription; it only announces
    // interest, the put rules above still decide which samples flow.
    g.allow(DeclareSubscriber, &format!("{p}/**"), &monitors, &everyone);

    // Clock: put by launchers, followed by every node.
    let clock = format!("{p}/_clock");
    g.allow(Put, &clock, &launchers, &nodes);
    g.allow(DeclareSubscriber, &clock, &nodes, &launchers);
    // Status: each node serves its own, launchers and the operator ask everyone's.
    let status_all = format!("{p}/*/_status/*");
    g.allow(Query, &status_all, &watchers, &nodes);
    // Liveliness: each node declares its own token; launchers and operator watch all tokens.
    let live_all = format!("{p}/*/_live/*");
    g.allow(DeclareLivelinessSubscriber, &live_all, &watchers, &nodes);
    g.allow(LivelinessQuery, &live_all, &watchers, &nodes);
    for n in &access.nodes {
        let me = [Principal::Node(n.id.clone())];
        // Lockstep acks: put by each node, read by the launchers (through `<prefix>/**`).
        g.allow(Put, &format!("{p}/{}/_ack", n.id), &me, &launchers);
        let status = format!("{p}/{}/_status/*", n.id);
        g.allow(DeclareQueryable, &status, &me, &watchers);
        g.allow(Reply, &status, &me, &watchers);
        let live = format!("{p}/{}/_live/*", n.id);
        let downstream = consumers_of_node(access, &n.id);
        g.allow(
            LivelinessToken,
            &live,
            &me,
            &union(&[&watchers, &downstream]),
        );
        // Nodes watch their upstream nodes' tokens (the safety gate reacts to a vanished input).
        let upstream: BTreeSet<&str> = n
            .inputs
            .iter()
            .map(|i| i.node.as_str())
            .filter(|u| *u != EXTERNAL)
            .collect();
        for u in upstream {
            let key = format!("{p}/{u}/_live/*");
            let up = [Principal::Node(u.to_string())];
            g.allow(DeclareLivelinessSubscriber, &key, &me, &up);
            g.allow(LivelinessQuery, &key, &me, &up);
        }
    }
    // Clocks: each launcher answers time queries from the other launchers and the operator
    // (`ps`), and tells its own machine's nodes the offsets it measured.
    g.allow(
        Query,
        &format!("{p}/_launcher/*/clock"),
        &watchers,
        &launchers,
    );
    for m in access.machines() {
        let key = format!("{p}/_launcher/{m}/clock");
        let me = [Principal::Launcher(m.clone())];
        let own_nodes: Vec<Principal> = access
            .nodes
            .iter()
            .filter(|n| n.machine() == m)
            .map(|n| Principal::Node(n.id.clone()))
            .collect();
        g.allow(DeclareQueryable, &key, &me, &watchers);
        g.allow(Reply, &key, &me, &watchers);
        g.allow(Put, &key, &me, &own_nodes);
        g.allow(DeclareSubscriber, &key, &own_nodes, &me);
    }
    // Swap: each launcher serves its own queryable, only the operator may ask.
    g.allow(
        Query,
        &format!("{p}/_launcher/*/swap"),
        &operator,
        &launchers,
    );
    for m in access.machines() {
        let key = format!("{p}/_launcher/{m}/swap");
        let me = [Principal::Launcher(m)];
        g.allow(DeclareQueryable, &key, &me, &operator);
        g.allow(Reply, &key, &me, &operator);
    }
    g
}

fn consumers_of_node(access: &GraphAccess, node: &str) -> Vec<Principal> {
    access
        .nodes
        .iter()
        .filter(|n| n.inputs.iter().any(|i| i.node == node))
        .map(|n| Principal::Node(n.id.clone()))
        .collect()
}

/// The `access_control` config for every session of the graph (nodes, launchers, console):
/// deny by default, subjects by certificate common name.
pub fn policy(access: &GraphAccess) -> Result<Value, AccessError> {
    access.validate()?;
    let grants = grants(access);
    let mut rules = Vec::new();
    let mut policies = Vec::new();
    let mut subjects = Vec::new();
    for who in access.principals() {
        let cn = who.common_name();
        let mut rule_ids = Vec::new();
        for flow in [Flow::Ingress, Flow::Egress] {
            // One rule per group of messages allowed on the same keys, to keep it readable.
            let mut by_keys: BTreeMap<&BTreeSet<String>, Vec<Message>> = BTreeMap::new();
            for ((p, f, m), keys) in &grants.0 {
                if *p == who && *f == flow {
                    by_keys.entry(keys).or_default().push(*m);
                }
            }
            let mut groups: Vec<_> = by_keys.into_iter().collect();
            groups.sort_by_key(|(_, ms)| ms.clone());
            for (keys, messages) in groups {
                let names: Vec<&str> = messages.iter().map(|m| m.name()).collect();
                let (word, flow_name) = match flow {
                    Flow::Ingress => ("from", "ingress"),
                    Flow::Egress => ("to", "egress"),
                };
                let id = format!("{word} {cn}: {}", names.join("+"));
                rules.push(json!({
                    "id": id,
                    "messages": names,
                    "flows": [flow_name],
                    "permission": "allow",
                    "key_exprs": keys,
                }));
                rule_ids.push(id);
            }
        }
        if rule_ids.is_empty() {
            continue;
        }
        subjects.push(json!({ "id": cn, "cert_common_names": [cn] }));
        policies.push(json!({ "id": cn, "rules": rule_ids, "subjects": [cn] }));
    }
    Ok(json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }))
}

/// The policy as commented JSON5 for people to review (`dressflow policy`).
pub fn policy_json5_pretty(access: &GraphAccess) -> Result<String, AccessError> {
    let value = policy(access)?;
    let body = serde_json::to_string_pretty(&value).unwrap_or_default();
    Ok(format!(
        "// zenoh access_control for graph `{}`: give it to every session of the graph.\n\
         // Subjects are certificate common names: node ids, `launcher@<machine>`, `operator`.\n\
         // `from X` (ingress) rules: what X may send to a session; `to X` (egress) rules: what a\n\
         // session may send to X. Anything not listed is denied.\n{body}\n",
        access.graph
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{dressflow_graph, small_graph};
    use zenoh::key_expr::keyexpr;

    /// Subjects whose rules for `flow` allow `message` on `key`, read back from the JSON.
    fn allowed(policy: &Value, flow: &str, message: &str, key: &str) -> BTreeSet<String> {
        let key = keyexpr::new(key).unwrap();
        let rules = policy["rules"].as_array().unwrap();
        let mut out = BTreeSet::new();
        for pol in policy["policies"].as_array().unwrap() {
            let hit = pol["rules"].as_array().unwrap().iter().any(|id| {
                rules.iter().any(|r| {
                    r["id"] == *id
                        && r["flows"].as_array().unwrap().iter().any(|f| f == flow)
                        && r["messages"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .any(|m| m == message)
                        && r["key_exprs"]
                            .as_array()
                            .unwrap()
                            .iter()
                            .any(|k| keyexpr::new(k.as_str().unwrap()).unwrap().includes(key))
                })
            });
            if hit {
                for s in pol["subjects"].as_array().unwrap() {
                    out.insert(s.as_str().unwrap().to_string());
                }
            }
        }
        out
    }

    fn set(items: &[&str]) -> BTreeSet<String> {
        items.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn only_the_producer_puts_each_data_key() {
        let g = dressflow_graph();
        let p = policy(&g).unwrap();
        for n in &g.nodes {
            for o in &n.outputs {
                let key = format!("dressflow/dress/{}/{o}", n.id);
                let mut expected = set(&[&n.id]);
                if n.id == "whill-bridge" {
                    expected.insert("launcher@whill-pi".into());
                }
                assert_eq!(allowed(&p, "ingress", "put", &key), expected, "{key}");
            }
        }
    }

    #[test]
    fn readers_are_consumers_recorders_launchers_and_operator() {
        let p = policy(&small_graph()).unwrap();
        assert_eq!(
            allowed(&p, "egress", "put", "dressflow/g/gate/cmd"),
            set(&["bridge", "launcher@local", "operator"])
        );
        assert_eq!(
            allowed(&p, "ingress", "declare_subscriber", "dressflow/g/gate/cmd"),
            set(&["bridge", "launcher@local", "operator"])
        );
        assert_eq!(
            allowed(&p, "ingress", "put", "dressflow/g/external/control"),
            set(&["operator"])
        );
        assert_eq!(
            allowed(&p, "ingress", "query", "dressflow/g/_launcher/local/swap"),
            set(&["operator"])
        );
        assert_eq!(
            allowed(
                &p,
                "ingress",
                "declare_queryable",
                "dressflow/g/_launcher/local/swap"
            ),
            set(&["launcher@local"])
        );
        assert_eq!(
            allowed(
                &p,
                "ingress",
                "liveliness_token",
                "dressflow/g/gate/_live/00000000000000ff"
            ),
            set(&["gate"])
        );
        assert_eq!(
            allowed(&p, "ingress", "put", "dressflow/g/_clock"),
            set(&["launcher@local"])
        );
        assert_eq!(
            allowed(&p, "ingress", "put", "dressflow/g/gate/_ack"),
            set(&["gate"])
        );
        assert_eq!(
            allowed(&p, "egress", "put", "dressflow/g/gate/_ack"),
            set(&["launcher@local"])
        );
    }

    #[test]
    fn the_recorder_may_subscribe_everything_but_receives_only_data() {
        let p = policy(&dressflow_graph()).unwrap();
        let subs = allowed(&p, "ingress", "declare_subscriber", "dressflow/dress/**");
        assert_eq!(
            subs,
            set(&["launcher@baxter-pc", "launcher@whill-pi", "recorder"])
        );
        assert!(
            allowed(&p, "egress", "put", "dressflow/dress/safety-gate/cmd").contains("recorder")
        );
        assert!(
            !allowed(&p, "egress", "put", "dressflow/dress/safety-gate/_ack").contains("recorder")
        );
    }

    #[test]
    fn each_launcher_tells_only_its_own_nodes_the_clock_offsets() {
        let p = policy(&dressflow_graph()).unwrap();
        let key = "dressflow/dress/_launcher/whill-pi/clock";
        assert_eq!(
            allowed(&p, "ingress", "put", key),
            set(&["launcher@whill-pi"])
        );
        assert_eq!(allowed(&p, "egress", "put", key), set(&["whill-bridge"]));
        assert_eq!(
            allowed(&p, "ingress", "declare_queryable", key),
            set(&["launcher@whill-pi"])
        );
        assert_eq!(
            allowed(&p, "ingress", "query", key),
            set(&["launcher@baxter-pc", "launcher@whill-pi", "operator"])
        );
    }

    #[test]
    fn zenoh_accepts_the_policy() {
        let mut config = zenoh::Config::default();
        let p = policy(&dressflow_graph()).unwrap();
        config
            .insert_json5("access_control", &p.to_string())
            .unwrap();
        let pretty = policy_json5_pretty(&dressflow_graph()).unwrap();
        assert!(pretty.starts_with("// zenoh access_control"));
    }
}
