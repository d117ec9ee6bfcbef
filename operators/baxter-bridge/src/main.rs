use dressflow::catalog::BaxterBridgeParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        baxter_bridge::with_backend(&init.params::<BaxterBridgeParams>()?, &init.node.id)
    })
}
