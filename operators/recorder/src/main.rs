//! The recorder node: `dressflow launch` starts it for `operator: recorder`.
fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(recorder::Recorder::new)
}
