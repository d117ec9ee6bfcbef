//! Which generation of each producer a consumer listens to across hot-swaps.
//!
//! During a make-before-break swap two instances of a node publish for a moment. Once a newer
//! generation has spoken, an older one's samples are dropped, so a consumer never acts on
//! both. If the newer instance then vanishes (a swap whose new instance failed after it had
//! spoken and was killed), the older one, still running, is listened to again.
use std::collections::HashMap;

/// The newest generation heard from each producing node, and the instance that spoke it.
#[derive(Default)]
pub(crate) struct Generations {
    newest: HashMap<String, (u32, u64)>,
}

impl Generations {
    /// Whether a sample of `source` from (`generation`, `instance`) is to be used.
    pub(crate) fn fresh(&mut self, source: &str, generation: u32, instance: u64) -> bool {
        match self.newest.get_mut(source) {
            Some((newest, _)) if generation < *newest => false,
            Some(entry) => {
                *entry = (generation, instance);
                true
            }
            None => {
                self.newest
                    .insert(source.to_string(), (generation, instance));
                true
            }
        }
    }

    /// An instance of `node` lost its liveliness; if it was the newest, any generation that
    /// still speaks is accepted again.
    pub(crate) fn gone(&mut self, node: &str, instance: u64) {
        if self.newest.get(node).is_some_and(|&(_, i)| i == instance) {
            self.newest.remove(node);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn older_generations_are_dropped_once_a_newer_one_spoke() {
        let mut g = Generations::default();
        assert!(g.fresh("inf", 0, 10));
        assert!(g.fresh("inf", 1, 11));
        assert!(!g.fresh("inf", 0, 10), "old instance during the overlap");
        assert!(g.fresh("inf", 1, 11));
        // The old instance stopping changes nothing.
        g.gone("inf", 10);
        assert!(!g.fresh("inf", 0, 10));
        assert!(g.fresh("other", 0, 1), "per producer");
    }

    #[test]
    fn the_old_instance_is_heard_again_when_the_new_one_dies() {
        let mut g = Generations::default();
        assert!(g.fresh("inf", 0, 10));
        assert!(g.fresh("inf", 1, 11));
        g.gone("inf", 11);
        assert!(g.fresh("inf", 0, 10));
        assert!(g.fresh("inf", 1, 12), "a later attempt takes over again");
        assert!(!g.fresh("inf", 0, 10));
    }
}
