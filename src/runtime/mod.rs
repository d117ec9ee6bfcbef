//! The operator runtime: an operator is a plain struct with a step function; the runtime owns
//! everything else (zenoh, time, liveliness, status, decoding, generations).
//!
//! Operators never read the wall clock: time arrives in the [`Context`], so the same operator
//! code runs live, in simulation and in deterministic replay.
mod generations;
mod node;
pub mod session;
pub mod status;

pub use generations::first_seq;
pub use node::{run_node, NodeArgs, NodeInit};

use crate::msg::{Body, MsgType, Sample};

/// What an operator's step may fail with; logged and counted by the runtime, never fatal.
pub type StepError = Box<dyn std::error::Error + Send + Sync>;

/// One thing that happened to an operator.
#[derive(Debug)]
pub enum Event<'a> {
    /// A decoded sample arrived on an input port.
    Input { port: &'a str, sample: &'a Sample },
    /// The periodic tick (see [`Operator::tick_period_ns`]) fell due.
    Tick,
    /// A sample seen on any data key of the graph (operators with `records_all`), with the
    /// exact bytes that were on the wire.
    Observed {
        key: &'a str,
        sample: &'a Sample,
        bytes: &'a [u8],
    },
    /// An upstream node gained or lost its last live instance.
    Liveliness { node: &'a str, alive: bool },
}

/// A dataflow operator.
pub trait Operator: Send + 'static {
    /// Reacts to one event; outputs go through `ctx.emit`.
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError>;

    /// Period of [`Event::Tick`], in graph-clock nanoseconds.
    fn tick_period_ns(&self) -> Option<u64> {
        None
    }

    /// Called once at shutdown; the last chance to emit (e.g. command the chair to stop).
    fn stop(&mut self, _ctx: &mut Context) {}

    /// Operator-specific figures for the status queryable (e.g. latencies).
    fn status(&self) -> serde_json::Value {
        serde_json::Value::Null
    }
}

/// Locks `m` even if a thread panicked while holding it: what these mutexes guard (a node's
/// core, a bridge's link state) stays consistent between statements, and one panicked thread
/// must not take the node down with it.
pub fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A boxed operator is an operator, so a node can pick its implementation when it starts
/// (a bridge's backend, from its params).
impl<O: Operator + ?Sized> Operator for Box<O> {
    fn step(&mut self, ctx: &mut Context, event: Event<'_>) -> Result<(), StepError> {
        (**self).step(ctx, event)
    }

    fn tick_period_ns(&self) -> Option<u64> {
        (**self).tick_period_ns()
    }

    fn stop(&mut self, ctx: &mut Context) {
        (**self).stop(ctx)
    }

    fn status(&self) -> serde_json::Value {
        (**self).status()
    }
}

/// Why an emit was refused (a programming error in the operator, reported not panicked).
#[derive(Debug, thiserror::Error)]
pub enum EmitError {
    #[error("no output port `{0}`")]
    UnknownPort(String),
    #[error("output `{port}` carries {want}, not {got}")]
    WrongType {
        port: String,
        want: MsgType,
        got: MsgType,
    },
}

/// What an operator sees of the runtime during one step.
pub struct Context {
    now_ns: u64,
    outputs: Vec<(String, MsgType)>,
    emitted: Vec<(usize, Body)>,
}

impl Context {
    /// A context for driving an operator directly (tests, offline paths, replay).
    pub fn new(outputs: &[(&str, MsgType)]) -> Context {
        Context {
            now_ns: 0,
            outputs: outputs.iter().map(|(n, t)| (n.to_string(), *t)).collect(),
            emitted: Vec::new(),
        }
    }

    /// The graph clock: wall time live, simulated or recorded time otherwise.
    pub fn now_ns(&self) -> u64 {
        self.now_ns
    }

    pub fn set_now_ns(&mut self, now_ns: u64) {
        self.now_ns = now_ns;
    }

    /// Queues a sample on an output port; the runtime stamps and publishes it after the step.
    pub fn emit(&mut self, port: &str, body: Body) -> Result<(), EmitError> {
        let i = self
            .outputs
            .iter()
            .position(|(n, _)| n == port)
            .ok_or_else(|| EmitError::UnknownPort(port.into()))?;
        let want = self.outputs[i].1;
        if body.msg_type() != want {
            return Err(EmitError::WrongType {
                port: port.into(),
                want,
                got: body.msg_type(),
            });
        }
        self.emitted.push((i, body));
        Ok(())
    }

    /// Takes what was emitted since the last call, as (output index, body).
    pub fn drain(&mut self) -> std::vec::Drain<'_, (usize, Body)> {
        self.emitted.drain(..)
    }

    /// Takes what was emitted, as (port name, body): for tests and offline drivers.
    pub fn take_emitted(&mut self) -> Vec<(String, Body)> {
        let names: Vec<String> = self.outputs.iter().map(|(n, _)| n.clone()).collect();
        self.emitted
            .drain(..)
            .map(|(i, b)| (names[i].clone(), b))
            .collect()
    }
}

/// The wall clock in ns since the Unix epoch: the graph clock of `clock: wall` graphs.
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
