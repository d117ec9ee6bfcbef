//! The launchers' half of clock offsets (see `runtime::clocks`): each launcher of a live graph
//! on several machines answers time queries, asks the others twice a second, and tells its own
//! nodes what it measured.
use graph::{keys, Graph};
use runtime::clocks::{self, ClockOffset, ClockReport};
use runtime::{lock, wall_ns};
use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tracing::{info, warn};

use crate::LaunchError;

/// How often the other launchers are asked.
const PERIOD: Duration = Duration::from_millis(500);
/// Exchanges kept per machine: the estimate is the one with the shortest round trip among
/// them, so an NTP step on either side is followed within this many periods.
const WINDOW: usize = 4;

/// Exchanges per machine.
#[derive(Default)]
struct Measured(BTreeMap<String, VecDeque<ClockOffset>>);

impl Measured {
    fn add(&mut self, machine: &str, o: ClockOffset) {
        let w = self.0.entry(machine.to_string()).or_default();
        if w.len() == WINDOW {
            w.pop_front();
        }
        w.push_back(o);
    }

    fn estimates(&self) -> BTreeMap<String, ClockOffset> {
        self.0
            .iter()
            .filter_map(|(m, w)| Some((m.clone(), *w.iter().min_by_key(|o| o.rtt_ns)?)))
            .collect()
    }
}

/// Runs while the launch does.
pub(crate) struct ClockSync {
    _queryable: zenoh::query::Queryable<()>,
    task: tokio::task::JoinHandle<()>,
}

impl Drop for ClockSync {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl ClockSync {
    /// Starts measuring, when the graph's stamps come from more than one clock.
    pub(crate) async fn start(
        session: &zenoh::Session,
        g: &Graph,
        machine: &str,
    ) -> Result<Option<ClockSync>, LaunchError> {
        if !clocks::spans_clocks(g) {
            return Ok(None);
        }
        let measured = Arc::new(Mutex::new(Measured::default()));
        let report = {
            let measured = measured.clone();
            let machine = machine.to_string();
            move || ClockReport {
                machine: machine.clone(),
                now_ns: wall_ns(),
                offsets: lock(&measured).estimates(),
            }
        };
        let own = keys::launcher_clock(g, machine);
        let answer = report.clone();
        let reply_key = own.clone();
        let queryable = session
            .declare_queryable(own.clone())
            .callback(move |q| {
                let doc = serde_json::to_vec(&answer()).unwrap_or_default();
                if let Err(e) = zenoh::Wait::wait(q.reply(reply_key.clone(), doc)) {
                    warn!("cannot answer a clock query: {e}");
                }
            })
            .await
            .map_err(|e| LaunchError::Zenoh(format!("cannot declare `{own}`: {e}")))?;
        let session = session.clone();
        let all = keys::launcher_clock(g, "*");
        let me = machine.to_string();
        let task = tokio::spawn(async move {
            let mut ticker = tokio::time::interval(PERIOD);
            let mut told: BTreeMap<String, i64> = BTreeMap::new();
            loop {
                ticker.tick().await;
                for (r, offset) in ask(&session, &all, PERIOD).await {
                    if r.machine != me {
                        lock(&measured).add(&r.machine, offset);
                    }
                }
                let now = report();
                for (m, o) in &now.offsets {
                    // Log a new machine and steps of more than 10 ms (NTP corrections).
                    if told
                        .get(m)
                        .is_none_or(|t| (t - o.offset_ns).abs() > 10_000_000)
                    {
                        info!(machine = %m, offset_ms = o.offset_ns as f64 * 1e-6, rtt_ms = o.rtt_ns as f64 * 1e-6, "clock offset of another machine");
                        told.insert(m.clone(), o.offset_ns);
                    }
                }
                let doc = serde_json::to_vec(&now).unwrap_or_default();
                if session.put(&own, doc).await.is_err() {
                    return;
                }
            }
        });
        Ok(Some(ClockSync {
            _queryable: queryable,
            task,
        }))
    }
}

/// Every launcher's clock report, with its offset against the asking session's clock.
pub async fn query_clocks(
    session: &zenoh::Session,
    g: &Graph,
    timeout: Duration,
) -> Vec<(ClockReport, ClockOffset)> {
    ask(session, &keys::launcher_clock(g, "*"), timeout).await
}

/// The clock reports of the launchers answering on `key`, each with its offset against this
/// session's clock, by machine.
async fn ask(
    session: &zenoh::Session,
    key: &str,
    timeout: Duration,
) -> Vec<(ClockReport, ClockOffset)> {
    let sent = wall_ns();
    let Ok(replies) = session.get(key).timeout(timeout).await else {
        return vec![];
    };
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        let received = wall_ns();
        if let Some(r) = reply
            .result()
            .ok()
            .and_then(|s| serde_json::from_slice::<ClockReport>(&s.payload().to_bytes()).ok())
        {
            let offset = clocks::exchange(sent, r.now_ns, received);
            out.push((r, offset));
        }
    }
    out.sort_by(|a, b| a.0.machine.cmp(&b.0.machine));
    out
}
