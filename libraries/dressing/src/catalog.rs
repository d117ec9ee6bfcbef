//! Every operator kind dressflow ships: what `validate`, `launch` and `replay` check a graph
//! against. Each kind declares itself in its own crate; this list only gathers them.
use graph::Catalog;
use operator::OperatorKind;

static KINDS: &[&OperatorKind] = &[
    &baxter_bridge::KIND,
    &whill_bridge::KIND,
    &preprocessor::KIND,
    &latent_sampler::KIND,
    &mrd_inferencer::KIND,
    &safety_gate::KIND,
    &recorder::KIND,
    &teleop::KIND,
];

/// The catalog of every shipped kind.
pub const CATALOG: Catalog = Catalog::complete(KINDS);
