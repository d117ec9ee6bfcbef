//! The operator SDK: what an operator crate needs and nothing more (no zenoh, no I/O).
//!
//! An operator is a plain struct with a step function; time arrives in the [`Context`], so the
//! same code runs live, in simulation and in deterministic replay. A kind's declaration
//! ([`OperatorKind`]) says everything the framework may know of it (ports, params, traits), so
//! the framework never decides by a kind's name. The node process that runs an operator on
//! zenoh is `dressflow-runtime`.
use msg::{Body, MsgType, Sample};
use serde::de::DeserializeOwned;

/// Params of an operator kind: deserialised from the node's `params`, unknown keys refused.
pub trait Params: DeserializeOwned + Default {
    /// Checks beyond types (ranges, combinations). Returns (param name, problem).
    fn check(&self) -> Result<(), (String, String)> {
        Ok(())
    }
}

/// A typed port of an operator kind. Operators name their ports through these constants, so
/// the declaration and the code that reads or emits a port cannot drift apart.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Port {
    pub name: &'static str,
    pub ty: MsgType,
}

impl Port {
    pub const fn new(name: &'static str, ty: MsgType) -> Port {
        Port { name, ty }
    }
}

/// When the launcher stops a node, relative to the others.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopStage {
    /// Actuators whose stop puts a device at rest (the wheelchair): before anything else goes.
    First,
    Normal,
    /// Observers (the recorder): after everything else, so they record the others' stop.
    Last,
}

/// What the framework needs to know of a kind beyond its ports.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Traits {
    /// Talks to a device (or simulates one): a replay plays its outputs from the recording.
    pub device: bool,
    /// Subscribes to every data key of the graph instead of typed inputs (a recorder).
    pub records_all: bool,
    pub stop: StopStage,
}

impl Traits {
    /// A kind that computes from its inputs.
    pub const COMPUTE: Traits = Traits {
        device: false,
        records_all: false,
        stop: StopStage::Normal,
    };
    /// A device bridge.
    pub const DEVICE: Traits = Traits {
        device: true,
        ..Traits::COMPUTE
    };
}

/// Ports, params and traits of one operator kind.
pub struct OperatorKind {
    pub name: &'static str,
    pub inputs: &'static [Port],
    pub outputs: &'static [Port],
    pub traits: Traits,
    check_params: fn(&serde_yaml::Value) -> Result<(), ParamError>,
}

/// A param problem, with the dotted path of the offending param inside `params`.
#[derive(Debug, Clone, PartialEq)]
pub struct ParamError {
    pub path: String,
    pub message: String,
}

impl OperatorKind {
    /// Declares a kind whose params are `P`.
    pub const fn new<P: Params>(
        name: &'static str,
        inputs: &'static [Port],
        outputs: &'static [Port],
        traits: Traits,
    ) -> OperatorKind {
        OperatorKind {
            name,
            inputs,
            outputs,
            traits,
            check_params: checker::<P>,
        }
    }
    pub fn input(&self, port: &str) -> Option<MsgType> {
        self.inputs.iter().find(|p| p.name == port).map(|p| p.ty)
    }
    pub fn output(&self, port: &str) -> Option<MsgType> {
        self.outputs.iter().find(|p| p.name == port).map(|p| p.ty)
    }
    pub fn check_params(&self, params: &serde_yaml::Value) -> Result<(), ParamError> {
        (self.check_params)(params)
    }
    /// The binary that implements this kind, looked up beside `dressflow` and on PATH.
    pub fn binary_name(&self) -> String {
        format!("dressflow-{}", self.name)
    }
}

/// Deserialises params (null = all defaults), reporting the path of the first bad one.
pub fn parse_params<P: Params>(value: &serde_yaml::Value) -> Result<P, ParamError> {
    if value.is_null() {
        let p = P::default();
        return p
            .check()
            .map(|()| p)
            .map_err(|(path, message)| ParamError { path, message });
    }
    let p: P = serde_path_to_error::deserialize(value.clone()).map_err(|e| {
        let path = e.path().to_string();
        ParamError {
            path: if path == "." { String::new() } else { path },
            message: e.into_inner().to_string(),
        }
    })?;
    p.check()
        .map_err(|(path, message)| ParamError { path, message })?;
    Ok(p)
}

fn checker<P: Params>(v: &serde_yaml::Value) -> Result<(), ParamError> {
    parse_params::<P>(v).map(|_| ())
}

/// The usual range check of a rate, period or gain param.
pub fn positive(name: &str, v: f64) -> Result<(), (String, String)> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err((name.into(), format!("must be a positive number, got {v}")))
    }
}

/// What an operator's step may fail with; logged and counted by the runtime, never fatal.
pub type StepError = Box<dyn std::error::Error + Send + Sync>;

/// One thing that happened to an operator.
#[derive(Debug)]
pub enum Event<'a> {
    /// A decoded sample arrived on an input port.
    Input { port: Port, sample: &'a Sample },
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
    pub fn new(outputs: &[Port]) -> Context {
        Context {
            now_ns: 0,
            outputs: outputs.iter().map(|p| (p.name.to_string(), p.ty)).collect(),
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
    pub fn emit(&mut self, port: Port, body: Body) -> Result<(), EmitError> {
        let i = self
            .outputs
            .iter()
            .position(|(n, _)| n == port.name)
            .ok_or_else(|| EmitError::UnknownPort(port.name.into()))?;
        let want = self.outputs[i].1;
        if body.msg_type() != want {
            return Err(EmitError::WrongType {
                port: port.name.into(),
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
