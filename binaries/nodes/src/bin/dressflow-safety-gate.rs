//! The safety gate node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&safety_gate::KIND, |init| {
        Ok(safety_gate::SafetyGate::new(&init.params()?))
    })
}
