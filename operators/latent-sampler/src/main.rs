use dressflow::catalog::LatentSamplerParams;

fn main() -> std::process::ExitCode {
    dressflow::runtime::run_node(|init| {
        let p = init.params::<LatentSamplerParams>()?;
        latent_sampler::Sampler::new(&init.resolve(&p.model), &p)
    })
}
