//! The latent sampler node.
fn main() -> std::process::ExitCode {
    runtime::run_node(&latent_sampler::KIND, |init| {
        let p: latent_sampler::LatentSamplerParams = init.params()?;
        latent_sampler::Sampler::new(&init.resolve(&p.model), &p)
    })
}
