//! The MRD inferencer node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&mrd_inferencer::KIND, |init| {
        let p: mrd_inferencer::MrdInferencerParams = init.params()?;
        mrd_inferencer::Inferencer::new(&init.resolve(&p.model), &p)
    })
}
