use dressflow::catalog::WhillBridgeParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        whill_bridge::SimWhill::new(&init.params::<WhillBridgeParams>()?)
    })
}
