//! `train`, `infer`, `model`, `bench`: placeholders until the MRD crate lands (issue 3).
use clap::Args;

#[derive(Args)]
pub struct TrainArgs {}
#[derive(Args)]
pub struct InferArgs {}
#[derive(Args)]
pub struct ModelArgs {}
#[derive(Args)]
pub struct BenchArgs {}

pub fn train(_: TrainArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
pub fn infer(_: InferArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
pub fn model(_: ModelArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
pub fn bench(_: BenchArgs) -> anyhow::Result<()> {
    anyhow::bail!("not built yet")
}
