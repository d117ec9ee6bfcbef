//! The recorder node: params from the graph, paths against the graph's folder.
use recorder::{Recorder, RecorderParams, SessionPart};
use runtime::{wall_ns, NodeInit, StepError};

fn main() -> std::process::ExitCode {
    runtime::run_node(&recorder::KIND, new)
}

fn new(init: &NodeInit) -> Result<Recorder, StepError> {
    let params: RecorderParams = init.params()?;
    let yaml = serde_yaml::to_string(init.graph)
        .map_err(|e| format!("cannot serialise the graph for the recording: {e}"))?;
    let graph = record::GraphMeta {
        name: init.graph.graph.clone(),
        yaml,
    };
    let params = RecorderParams {
        dir: init.resolve(&params.dir),
        file: params.file.as_deref().map(|f| init.resolve(f)),
        ..params
    };
    let part = SessionPart {
        // Run on its own, a recorder's session is just itself.
        session: init
            .session
            .clone()
            .unwrap_or_else(|| format!("{:016x}", std::process::id() as u64 ^ wall_ns() << 20)),
        generation: init.generation,
    };
    Ok(Recorder::with_params(&params, graph, part)?)
}
