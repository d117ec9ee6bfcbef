//! The Baxter bridge node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&baxter_bridge::KIND, |init| {
        baxter_bridge::with_backend(&init.params()?, &init.node.id)
    })
}
