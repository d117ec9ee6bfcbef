//! The preprocessor node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&preprocessor::KIND, |init| {
        Ok(preprocessor::Preprocessor::new(&init.params()?))
    })
}
