use dressflow::catalog::MrdInferencerParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        let p = init.params::<MrdInferencerParams>()?;
        mrd_inferencer::Inferencer::new(&init.resolve(&p.model), &p)
    })
}
