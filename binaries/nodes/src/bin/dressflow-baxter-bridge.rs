//! The Baxter bridge node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&baxter_bridge::KIND, |init| {
        let commands = init.node.inputs.contains_key(baxter_bridge::COMMAND.name);
        baxter_bridge::with_backend(&init.params()?, &init.node.id, commands)
    })
}
