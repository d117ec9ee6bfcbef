use dressflow::catalog::PreprocessorParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        Ok(preprocessor::Preprocessor::new(
            &init.params::<PreprocessorParams>()?,
        ))
    })
}
