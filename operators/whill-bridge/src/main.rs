use dressflow::catalog::WhillBridgeParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        whill_bridge::with_backend(&init.params::<WhillBridgeParams>()?)
    })
}
