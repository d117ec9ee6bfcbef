//! The MRD inferencer node.
fn main() -> std::process::ExitCode {
    // First: std reads the CPU's features once, at the first question.
    let confined = mrd::simd::confine_process();
    runtime::run_node(&mrd_inferencer::KIND, |init| {
        mrd::simd::warn_unconfined(confined);
        let p: mrd_inferencer::MrdInferencerParams = init.params()?;
        mrd_inferencer::Inferencer::new(&init.resolve(&p.model), &p)
    })
}
