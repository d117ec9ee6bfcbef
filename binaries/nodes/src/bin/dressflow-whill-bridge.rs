//! The WHILL bridge node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&whill_bridge::KIND, |init| {
        whill_bridge::with_backend(&init.params()?, &init.base_dir)
    })
}
