//! Real zenoh sessions on 127.0.0.1 with the graph's certificates and policy.
//!
//! Legitimate sessions carry the full config from `security::secure`; intruders carry only what
//! they could have (a stolen node certificate without the policy, another CA, no certificate),
//! so what stops them is the other sessions' TLS and ingress/egress rules. Every wait polls
//! against a deadline, and every "nothing arrived" is checked after a positive control (a
//! legitimate message on the same link arrived several times) with the intruder's link up.

use std::{
    net::TcpListener,
    path::PathBuf,
    sync::{Arc, Mutex},
    thread,
    time::{Duration, Instant},
};

use anyhow::{bail, Result};
use security::{GraphAccess, KeyStore, NodeAccess, Port, Principal};
use serde_json::{json, Value};
use zenoh::{config::ZenohId, Config, Session, Wait};

const DEADLINE: Duration = Duration::from_secs(20);
/// Legitimate samples to see before concluding an intruder's would have arrived too.
const ENOUGH: usize = 10;

fn node(id: &str, outputs: &[&str], inputs: &[(&str, &str)]) -> NodeAccess {
    NodeAccess {
        id: id.into(),
        machine: None,
        outputs: outputs.iter().map(|s| s.to_string()).collect(),
        inputs: inputs.iter().map(|(n, o)| Port::new(*n, *o)).collect(),
        records_all: false,
    }
}

/// `a/out` → `gate` (also reads `external/control`) → `gate/cmd` → `bridge`.
fn graph() -> GraphAccess {
    GraphAccess {
        graph: "g".into(),
        nodes: vec![
            node("a", &["out"], &[]),
            node("gate", &["cmd"], &[("a", "out"), ("external", "control")]),
            node("bridge", &[], &[("gate", "cmd")]),
        ],
        launcher_puts: vec![],
    }
}

fn keys(name: &str) -> Result<(PathBuf, KeyStore)> {
    let dir = std::env::temp_dir().join(format!("dressflow-sec-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let store = security::init_keys(&graph(), &dir, false)?;
    Ok((dir, store))
}

fn free_port() -> Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

fn set(config: &mut Config, key: &str, value: Value) -> Result<()> {
    config
        .insert_json5(key, &value.to_string())
        .map_err(|e| anyhow::anyhow!("{key}: {e}"))
}

/// A peer that talks only to the endpoints it is given.
fn base(listen: &[String], connect: &[String]) -> Result<Config> {
    let mut c = Config::default();
    set(&mut c, "mode", json!("peer"))?;
    set(&mut c, "scouting/multicast/enabled", json!(false))?;
    set(&mut c, "scouting/gossip/enabled", json!(false))?;
    set(&mut c, "listen/endpoints", json!(listen))?;
    set(&mut c, "connect/endpoints", json!(connect))?;
    set(
        &mut c,
        "connect/retry",
        json!({ "period_init_ms": 100, "period_max_ms": 500 }),
    )?;
    Ok(c)
}

fn open(config: Config) -> Result<Session> {
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("open: {e}"))
}

/// A session of the graph with its certificate and the graph's policy.
fn member(
    store: &KeyStore,
    who: Principal,
    listen: &[String],
    connect: &[String],
) -> Result<Session> {
    let mut c = base(listen, connect)?;
    let policy = security::policy(&graph())?;
    security::secure(&mut c, &store.identity(&who)?, &policy)?;
    open(c)
}

/// A session holding `who`'s certificate from `store` but ignoring the policy (a stolen key);
/// it trusts `trusted`'s CA (a CA certificate is no secret).
fn rogue(
    store: &KeyStore,
    trusted: &KeyStore,
    who: Principal,
    listen: &[String],
    connect: &[String],
) -> Result<Session> {
    let mut c = base(listen, connect)?;
    let mut identity = store.identity(&who)?;
    identity.ca_certificate = trusted.identity(&who)?.ca_certificate;
    set(
        &mut c,
        "transport/link/tls",
        security::tls_config(&identity)?,
    )?;
    open(c)
}

fn tls(port: u16) -> String {
    format!("{}/127.0.0.1:{port}", security::PROTOCOL)
}

fn wait_until(what: &str, mut done: impl FnMut() -> bool) -> Result<()> {
    let start = Instant::now();
    while !done() {
        if start.elapsed() > DEADLINE {
            bail!("timed out waiting for {what}");
        }
        thread::sleep(Duration::from_millis(20));
    }
    Ok(())
}

fn peers(s: &Session) -> Vec<ZenohId> {
    s.info().peers_zid().wait().collect()
}

fn wait_linked(a: &Session, b: &Session) -> Result<()> {
    let (za, zb) = (a.zid(), b.zid());
    wait_until("the link", || {
        peers(a).contains(&zb) && peers(b).contains(&za)
    })
}

/// Payloads received on `key`, for as long as the session lives.
fn collect(s: &Session, key: &str) -> Result<Arc<Mutex<Vec<String>>>> {
    let got = Arc::new(Mutex::new(Vec::new()));
    let sink = got.clone();
    s.declare_subscriber(key)
        .callback(move |sample| {
            let text = sample
                .payload()
                .try_to_string()
                .unwrap_or_default()
                .to_string();
            sink.lock().unwrap().push(text);
        })
        .background()
        .wait()
        .map_err(|e| anyhow::anyhow!("subscribe {key}: {e}"))?;
    Ok(got)
}

fn count(got: &Mutex<Vec<String>>, from: &str) -> usize {
    got.lock()
        .unwrap()
        .iter()
        .filter(|p| p.starts_with(from))
        .count()
}

/// Every sender puts `<name> #i` on `key` until `receiver_got` has [`ENOUGH`] from `expected`.
fn put_until(
    senders: &[(&str, &Session)],
    key: &str,
    got: &Mutex<Vec<String>>,
    expected: &str,
) -> Result<()> {
    let mut i = 0;
    wait_until(&format!("{expected}'s samples on {key}"), || {
        i += 1;
        for (name, s) in senders {
            // An intruder's put may fail locally; only what arrives matters.
            let _ = s.put(key, format!("{name} #{i}")).wait();
        }
        count(got, expected) >= ENOUGH
    })
}

#[test]
fn peers_without_a_certificate_cannot_connect() -> Result<()> {
    let (dir, store) = keys("nocert")?;
    let port = free_port()?;
    let bridge = member(&store, Principal::Node("bridge".into()), &[tls(port)], &[])?;
    let got = collect(&bridge, "dressflow/g/gate/cmd")?;
    let gate = member(&store, Principal::Node("gate".into()), &[], &[tls(port)])?;
    let plain = open(base(&[], &[format!("tcp/127.0.0.1:{port}")])?)?;
    let mut anonymous = base(&[], &[tls(port)])?;
    // Trusts the graph's CA but has no certificate of its own to present.
    let ca = store.identity(&Principal::Operator)?.ca_certificate;
    set(
        &mut anonymous,
        "transport/link/tls",
        json!({ "root_ca_certificate": ca }),
    )?;
    let anonymous = open(anonymous)?;

    wait_linked(&bridge, &gate)?;
    put_until(
        &[
            ("plain", &plain),
            ("anonymous", &anonymous),
            ("gate", &gate),
        ],
        "dressflow/g/gate/cmd",
        &got,
        "gate",
    )?;
    assert_eq!(peers(&bridge), vec![gate.zid()]);
    assert!(peers(&plain).is_empty() && peers(&anonymous).is_empty());
    assert_eq!(count(&got, "plain") + count(&got, "anonymous"), 0);

    // A secured session does not even listen on plain tcp.
    let mut c = base(&[format!("tcp/127.0.0.1:{}", free_port()?)], &[])?;
    security::secure(
        &mut c,
        &store.identity(&Principal::Node("a".into()))?,
        &security::policy(&graph())?,
    )?;
    assert!(zenoh::open(c).wait().is_err(), "listened on tcp");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn peers_with_another_graph_ca_cannot_connect_either_way() -> Result<()> {
    let (dir, store) = keys("ca-ours")?;
    let (other_dir, other) = keys("ca-other")?;
    let (port, rogue_port) = (free_port()?, free_port()?);
    // The impostor has the same CN as the real producer, from another `keys init`.
    let impostor = rogue(
        &other,
        &store,
        Principal::Node("gate".into()),
        &[tls(rogue_port)],
        &[tls(port)],
    )?;
    let bridge = member(
        &store,
        Principal::Node("bridge".into()),
        &[tls(port)],
        &[tls(rogue_port)],
    )?;
    let got = collect(&bridge, "dressflow/g/gate/cmd")?;
    let gate = member(&store, Principal::Node("gate".into()), &[], &[tls(port)])?;

    wait_linked(&bridge, &gate)?;
    put_until(
        &[("impostor", &impostor), ("gate", &gate)],
        "dressflow/g/gate/cmd",
        &got,
        "gate",
    )?;
    assert_eq!(peers(&bridge), vec![gate.zid()]);
    assert!(peers(&impostor).is_empty());
    assert_eq!(count(&got, "impostor"), 0);
    std::fs::remove_dir_all(dir)?;
    std::fs::remove_dir_all(other_dir)?;
    Ok(())
}

/// `listener` subscribes to `key`; `legit` and a rogue session holding `intruder`'s valid
/// certificate (but not the policy) both put on it: only `legit`'s puts may arrive.
fn only_legit_puts_arrive(
    tag: &str,
    listener: Principal,
    key: &str,
    legit: (&str, Principal),
    intruder: &str,
) -> Result<()> {
    let (dir, store) = keys(tag)?;
    let port = free_port()?;
    let sink = member(&store, listener, &[tls(port)], &[])?;
    let got = collect(&sink, key)?;
    let good = member(&store, legit.1, &[], &[tls(port)])?;
    let bad = rogue(
        &store,
        &store,
        Principal::Node(intruder.into()),
        &[],
        &[tls(port)],
    )?;

    wait_linked(&sink, &good)?;
    wait_linked(&sink, &bad)?;
    put_until(&[(intruder, &bad), (legit.0, &good)], key, &got, legit.0)?;
    assert_eq!(count(&got, intruder), 0, "{:?}", got.lock().unwrap());
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

#[test]
fn only_the_producer_reaches_the_consumer() -> Result<()> {
    only_legit_puts_arrive(
        "producer",
        Principal::Node("bridge".into()),
        "dressflow/g/gate/cmd",
        ("gate", Principal::Node("gate".into())),
        "a",
    )
}

#[test]
fn only_the_operator_puts_external_inputs() -> Result<()> {
    only_legit_puts_arrive(
        "external",
        Principal::Node("gate".into()),
        "dressflow/g/external/control",
        ("operator", Principal::Operator),
        "a",
    )
}

/// Replies to a query on the launchers' swap keys, as the CLI asks them.
fn ask_swap(s: &Session, who: &str, timeout: Duration) -> Result<Vec<String>> {
    let replies = s
        .get("dressflow/g/_launcher/*/swap")
        .payload(who)
        .timeout(timeout)
        .wait()
        .map_err(|e| anyhow::anyhow!("get: {e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            out.push(
                sample
                    .payload()
                    .try_to_string()
                    .unwrap_or_default()
                    .to_string(),
            );
        }
    }
    Ok(out)
}

#[test]
fn only_the_operator_queries_a_launchers_swap() -> Result<()> {
    let (dir, store) = keys("swap")?;
    let port = free_port()?;
    let launcher = member(
        &store,
        Principal::Launcher("local".into()),
        &[tls(port)],
        &[],
    )?;
    let seen = Arc::new(Mutex::new(Vec::new()));
    let log = seen.clone();
    let key = "dressflow/g/_launcher/local/swap";
    let _queryable = launcher
        .declare_queryable(key)
        .callback(move |q| {
            let asker = q
                .payload()
                .and_then(|p| p.try_to_string().ok().map(|s| s.to_string()))
                .unwrap_or_default();
            log.lock().unwrap().push(asker);
            let _ = q.reply(key, "swapped").wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("queryable: {e}"))?;
    let operator = member(&store, Principal::Operator, &[], &[tls(port)])?;
    let gate = rogue(
        &store,
        &store,
        Principal::Node("gate".into()),
        &[],
        &[tls(port)],
    )?;

    wait_linked(&launcher, &operator)?;
    wait_linked(&launcher, &gate)?;
    let start = Instant::now();
    while ask_swap(&operator, "operator", Duration::from_millis(500))? != ["swapped"] {
        if start.elapsed() > DEADLINE {
            bail!("the operator's swap query got no reply");
        }
    }
    for _ in 0..5 {
        assert!(ask_swap(&gate, "gate", Duration::from_millis(300))?.is_empty());
    }
    let seen = seen.lock().unwrap();
    assert!(seen.iter().all(|s| s == "operator"), "{seen:?}");
    std::fs::remove_dir_all(dir)?;
    Ok(())
}

/// The policy must not break the control plane: launchers see node tokens and read their
/// status; a token declared in another node's name is not seen.
#[test]
fn liveliness_and_status_work_for_their_owners_only() -> Result<()> {
    let (dir, store) = keys("control")?;
    let port = free_port()?;
    let launcher = member(
        &store,
        Principal::Launcher("local".into()),
        &[tls(port)],
        &[],
    )?;
    let tokens = Arc::new(Mutex::new(Vec::new()));
    let sink = tokens.clone();
    launcher
        .liveliness()
        .declare_subscriber("dressflow/g/*/_live/*")
        .history(true)
        .callback(move |s| sink.lock().unwrap().push(s.key_expr().to_string()))
        .background()
        .wait()
        .map_err(|e| anyhow::anyhow!("liveliness subscriber: {e}"))?;
    let gate = member(&store, Principal::Node("gate".into()), &[], &[tls(port)])?;
    let a = rogue(
        &store,
        &store,
        Principal::Node("a".into()),
        &[],
        &[tls(port)],
    )?;
    wait_linked(&launcher, &gate)?;
    wait_linked(&launcher, &a)?;
    let forged = "dressflow/g/gate/_live/00000000000000aa";
    let _forged = a
        .liveliness()
        .declare_token(forged)
        .wait()
        .map_err(|e| anyhow::anyhow!("token: {e}"))?;
    let real = "dressflow/g/gate/_live/00000000000000bb";
    let _real = gate
        .liveliness()
        .declare_token(real)
        .wait()
        .map_err(|e| anyhow::anyhow!("token: {e}"))?;
    let status = "dressflow/g/gate/_status/00000000000000bb";
    let _status = gate
        .declare_queryable(status)
        .callback(move |q| {
            let _ = q.reply(status, "{}").wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("queryable: {e}"))?;

    wait_until("gate's token", || {
        tokens.lock().unwrap().iter().any(|k| k == real)
    })?;
    let start = Instant::now();
    loop {
        let replies = launcher
            .get("dressflow/g/*/_status/*")
            .timeout(Duration::from_millis(500))
            .wait()
            .map_err(|e| anyhow::anyhow!("get: {e}"))?;
        let keys: Vec<String> = std::iter::from_fn(|| replies.recv().ok())
            .filter_map(|r| r.result().ok().map(|s| s.key_expr().to_string()))
            .collect();
        if keys == [status] {
            break;
        }
        if start.elapsed() > DEADLINE {
            bail!("no status reply from gate");
        }
    }
    // A liveliness query made now sees the same: the real token only.
    let replies = launcher
        .liveliness()
        .get("dressflow/g/*/_live/*")
        .timeout(Duration::from_millis(500))
        .wait()
        .map_err(|e| anyhow::anyhow!("liveliness get: {e}"))?;
    let alive: Vec<String> = std::iter::from_fn(|| replies.recv().ok())
        .filter_map(|r| r.result().ok().map(|s| s.key_expr().to_string()))
        .collect();
    assert_eq!(alive, [real]);
    assert!(!tokens.lock().unwrap().iter().any(|k| k == forged));
    std::fs::remove_dir_all(dir)?;
    Ok(())
}
