//! The teleop node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&teleop::KIND, |init| {
        Ok(teleop::Teleop::new(&init.params()?)?)
    })
}
