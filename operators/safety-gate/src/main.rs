use dressflow::catalog::SafetyGateParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        Ok(safety_gate::SafetyGate::new(
            &init.params::<SafetyGateParams>()?,
        ))
    })
}
