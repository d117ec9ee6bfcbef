//! Dispatch: every event of a node, from whichever zenoh callback delivers it, through one
//! [`Core`] under one mutex, so an operator sees a single ordered stream, never needs locks of
//! its own, and a sample costs no thread hand-off on its way through. A slow operator holds the
//! callback: in a lockstep replay that pushes back to the producer (its publishers block); live,
//! the producer's full link drops samples instead (see [`crate::net::congestion`]). Ticks fire
//! here too, at their deadline on the graph clock.
use crate::clocks::{ClockReport, RemoteClocks};
use crate::generations::Generations;
use crate::status::{InputCounts, NodeStatus, StepTimes};
use crate::throttle::{Kind, Throttle};
use crate::wall_ns;
use msg::{Barrier, Body, DecodeError, Header, MsgType, Sample};
use operator::{lock, Context, Event, Operator, Port};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::{error, warn};
use zenoh::Wait;

/// What a zenoh callback hands to the node.
pub(crate) enum Msg<'a> {
    Data {
        port: usize,
        bytes: &'a [u8],
    },
    Observed {
        key: &'a str,
        bytes: &'a [u8],
    },
    Clock(&'a [u8]),
    /// The machine's launcher on the other machines' clocks.
    ClockReport(&'a [u8]),
    Live {
        node: &'a str,
        instance: u64,
        alive: bool,
    },
}

pub(crate) struct InputPort {
    pub(crate) port: Port,
    /// Lockstep: the last barrier epoch seen on this port.
    pub(crate) reached: Option<u64>,
    /// External keys carry no barriers, so lockstep does not wait for them.
    pub(crate) external: bool,
    /// The node whose output this port reads: its generations are tracked under this name,
    /// not the header's `source`, which any producer may write (the access policy vouches
    /// only for who put on the key).
    pub(crate) upstream: String,
}

/// Everything the callbacks share: the operator and the runtime state around it.
pub(crate) struct Core<O: Operator> {
    pub(crate) op: O,
    pub(crate) ctx: Context,
    pub(crate) header: Header,
    pub(crate) seqs: Vec<u64>,
    pub(crate) publishers: Vec<zenoh::pubsub::Publisher<'static>>,
    /// Lockstep acknowledgements.
    pub(crate) ack: Option<zenoh::pubsub::Publisher<'static>>,
    /// Lockstep: the replay's subscription to the acknowledgements has reached this node
    /// (see [`Core::ack_heard`]).
    pub(crate) ack_heard: bool,
    pub(crate) status: Arc<Mutex<NodeStatus>>,
    pub(crate) output_names: Vec<String>,
    pub(crate) ports: Vec<InputPort>,
    pub(crate) node: String,
    pub(crate) lockstep: bool,
    /// Lockstep inputs held until their epoch is released.
    pub(crate) pending: Vec<Pending>,
    /// Set at shutdown: later events are ignored.
    pub(crate) stopped: bool,
    /// How long the operator took per input sample (status only; never seen by operators).
    pub(crate) step_times: StepTimes,
    /// Which generation of each producer is listened to.
    pub(crate) generations: Generations,
    pub(crate) live: BTreeMap<String, HashSet<u64>>,
    pub(crate) follows_clock: bool,
    pub(crate) clock_ns: u64,
    pub(crate) next_tick: Option<u64>,
    pub(crate) last_snapshot: Instant,
    /// Lockstep: epochs announced on the clock key, waiting for all ports to align.
    pub(crate) clock_barriers: VecDeque<Barrier>,
    /// Offsets of the clocks of other machines whose nodes feed this one (live graphs).
    pub(crate) clocks: Option<RemoteClocks>,
    /// Warnings about rejected samples.
    pub(crate) rejects: Throttle,
}

impl<O: Operator> Core<O> {
    /// Handles one delivered event.
    pub(crate) fn handle(&mut self, msg: Msg<'_>) {
        if self.stopped {
            return;
        }
        match msg {
            Msg::Data { port, bytes } => {
                let Some(mut sample) = self.decode(port, bytes) else {
                    return;
                };
                if let Some(clocks) = &self.clocks {
                    sample.header.stamp_ns =
                        clocks.to_local(port, sample.header.stamp_ns, wall_ns());
                }
                if let Body::Barrier(b) = sample.body {
                    if self.lockstep {
                        self.ports[port].reached = Some(b.epoch);
                        self.try_release();
                    }
                    return;
                }
                if !self.fresh_generation(port, &sample) {
                    self.count(port, |c| c.stale_generation += 1);
                    return;
                }
                if self.lockstep && !self.ports[port].external {
                    // A sample belongs to the epoch whose barrier its port has not yet passed.
                    let epoch = self.ports[port].reached.map_or(0, |e| e + 1);
                    self.pending.push(Pending {
                        epoch,
                        port,
                        sample,
                    });
                    return;
                }
                if !self.follows_clock {
                    self.fire_ticks_until(wall_ns());
                } else if self.clock_ns == 0 && !self.lockstep {
                    // Before the first clock sample (a node started into a running graph, as
                    // a hot-swap does), graph time is at least the input's stamp: outputs
                    // are never stamped 0.
                    self.fire_ticks_until(sample.header.stamp_ns);
                }
                self.step(Event::Input {
                    port: self.ports[port].port,
                    sample: &sample,
                });
            }
            Msg::Observed { key, bytes } => match Sample::decode(bytes) {
                Ok(sample) if !matches!(sample.body, Body::Barrier(_)) => {
                    let source = &sample.header.source;
                    let mut status = self.status();
                    match status.observed.get_mut(source) {
                        Some(n) => *n += 1,
                        None => {
                            status.observed.insert(source.clone(), 1);
                        }
                    }
                    drop(status);
                    if !self.follows_clock {
                        self.ctx.set_now_ns(wall_ns());
                    }
                    self.step(Event::Observed {
                        key,
                        sample: &sample,
                        bytes,
                    });
                }
                Ok(_) => {}
                Err(e) => self.warn_rejected(("observed", "malformed"), || {
                    format!("not recorded ({key}): {e}")
                }),
            },
            Msg::Clock(bytes) => match Sample::decode(bytes) {
                Ok(Sample {
                    body: Body::Clock(c),
                    ..
                }) => self.fire_ticks_until(c.now_ns),
                Ok(Sample {
                    body: Body::Barrier(b),
                    ..
                }) if self.lockstep => {
                    self.clock_barriers.push_back(b);
                    self.try_release();
                }
                Ok(_) => {}
                Err(e) => {
                    self.warn_rejected(("clock", "malformed"), || format!("bad clock sample: {e}"))
                }
            },
            Msg::ClockReport(bytes) => match serde_json::from_slice::<ClockReport>(bytes) {
                Ok(report) => {
                    if let Some(c) = &mut self.clocks {
                        c.update(report);
                    }
                }
                Err(e) => self.warn_rejected(("clock report", "malformed"), || {
                    format!("bad clock report from the launcher: {e}")
                }),
            },
            Msg::Live {
                node,
                instance,
                alive,
            } => {
                let set = self.live.entry(node.to_string()).or_default();
                let was = !set.is_empty();
                if alive {
                    set.insert(instance);
                } else {
                    set.remove(&instance);
                }
                let is = !set.is_empty();
                if !alive {
                    self.generations.gone(node, instance);
                }
                if was != is {
                    if is {
                        tracing::info!(upstream = node, "upstream node live");
                    } else {
                        tracing::warn!(upstream = node, "upstream node gone");
                    }
                    if !self.follows_clock {
                        self.ctx.set_now_ns(wall_ns());
                    }
                    self.step(Event::Liveliness { node, alive: is });
                }
            }
        }
    }

    fn status(&self) -> std::sync::MutexGuard<'_, NodeStatus> {
        lock(&self.status)
    }

    fn count(&self, port: usize, f: impl FnOnce(&mut InputCounts)) {
        if let Some(c) = self.status().inputs.get_mut(self.ports[port].port.name) {
            f(c);
        }
    }

    /// Decodes and type-checks one input sample; malformed ones are logged, counted, dropped.
    fn decode(&mut self, index: usize, bytes: &[u8]) -> Option<Sample> {
        let port = self.ports[index].port;
        let dropped = |why: String| format!("dropped a sample on port `{}`: {why}", port.name);
        match Sample::decode(bytes) {
            Ok(s) if s.body.msg_type() == port.ty || s.body.msg_type() == MsgType::Barrier => {
                self.count(index, |c| c.received += 1);
                return Some(s);
            }
            Ok(s) => {
                self.count(index, |c| c.wrong_type += 1);
                let got = s.body.msg_type();
                self.warn_rejected((port.name, "wrong type"), || {
                    dropped(format!("a {got} sample: the port takes {}", port.ty))
                });
            }
            Err(e @ DecodeError::Version { .. }) => {
                self.count(index, |c| c.wrong_version += 1);
                self.warn_rejected((port.name, "wrong version"), || dropped(e.to_string()));
            }
            Err(e) => {
                self.count(index, |c| c.malformed += 1);
                self.warn_rejected((port.name, "malformed"), || dropped(e.to_string()));
            }
        }
        None
    }

    /// Logs a rejected sample, at most once a second per `kind` (where, and why).
    fn warn_rejected(&mut self, kind: Kind, message: impl FnOnce() -> String) {
        match self.rejects.admit(kind, Instant::now()) {
            Some(0) => warn!("{}", message()),
            Some(held) => warn!("{} (and {held} more like it in the last second)", message()),
            None => {}
        }
    }

    /// Drops samples from an older generation of a node once a newer one has spoken.
    fn fresh_generation(&mut self, port: usize, s: &Sample) -> bool {
        let h = &s.header;
        self.generations
            .fresh(&self.ports[port].upstream, h.generation, h.instance)
    }

    pub(crate) fn step(&mut self, event: Event<'_>) {
        let input = matches!(event, Event::Input { .. });
        let started = Instant::now();
        let result = self.op.step(&mut self.ctx, event);
        if input {
            self.step_times.record(started.elapsed());
        }
        if let Err(e) = result {
            error!("step failed: {e}");
            let mut s = self.status();
            s.step_errors += 1;
            s.last_error = Some(e.to_string());
        }
        self.publish_emitted();
        if self.last_snapshot.elapsed() > Duration::from_millis(100) {
            self.last_snapshot = Instant::now();
            let v = self.op.status();
            let (p50, p99) = self.step_times.percentiles();
            let mut s = self.status();
            s.operator_status = v;
            s.step_us_p50 = p50;
            s.step_us_p99 = p99;
        }
    }

    pub(crate) fn publish_emitted(&mut self) {
        let stamp = self.ctx.now_ns();
        let emitted: Vec<(usize, Body)> = self.ctx.drain().collect();
        for (i, body) in emitted {
            self.header.seq = self.seqs[i];
            self.header.stamp_ns = stamp;
            self.seqs[i] += 1;
            self.put(i, body);
        }
    }

    pub(crate) fn put(&self, i: usize, body: Body) {
        let header = self.header.clone();
        let bytes = Sample { header, body }.encode();
        match self.publishers[i].put(bytes).wait() {
            Ok(()) => {
                if let Some(c) = self.status().outputs.get_mut(&self.output_names[i]) {
                    c.sent += 1;
                }
            }
            Err(e) => error!(output = %self.output_names[i], "publish failed: {e}"),
        }
    }

    /// Advances the clock to `now`, firing every tick that falls due on the way (at its own
    /// deadline when following a clock, so ticks are the same in every run).
    pub(crate) fn fire_ticks_until(&mut self, now: u64) {
        let period = self.op.tick_period_ns().filter(|&p| p > 0);
        if let (Some(p), None) = (period, self.next_tick) {
            // First clock reading: ticks fall on multiples of the period, so every run of the
            // same recording ticks at the same graph times.
            self.next_tick = Some(now.div_ceil(p) * p);
        }
        if let (Some(period), Some(mut next)) = (period, self.next_tick) {
            let missed = now.saturating_sub(next) / period;
            if !self.lockstep && missed > MAX_TICK_BURST {
                // A live graph clock that leaps ahead (a broken or forged clock sample) must
                // not keep the node busy firing every tick in between.
                self.warn_rejected(("clock", "leap"), || {
                    format!(
                        "the graph clock leapt {missed} tick periods ahead; ticking from now on"
                    )
                });
                next = now - now % period;
            }
            while next <= now {
                self.ctx
                    .set_now_ns(if self.follows_clock { next } else { now });
                self.step(Event::Tick);
                next = if self.follows_clock {
                    next + period
                } else {
                    // Live: skip ticks that were missed rather than bursting.
                    (next + period).max(now + 1)
                };
            }
            self.next_tick = Some(next);
        }
        self.clock_ns = self.clock_ns.max(now);
        self.ctx.set_now_ns(self.clock_ns);
    }
}

/// The most ticks a live node fires to catch up with its graph clock; a lockstep replay fires
/// every one.
const MAX_TICK_BURST: u64 = 1000;

/// A lockstep input held until its epoch is released.
pub(crate) struct Pending {
    pub(crate) epoch: u64,
    pub(crate) port: usize,
    pub(crate) sample: Sample,
}
