//! Warnings about rejected samples, at most one a second per kind. A peer can send garbage
//! as fast as the link carries it; logging each one would make the node's stderr the
//! bottleneck (its pipe fills, the callback holding the core blocks on the write, and the node
//! stops answering, even SIGTERM). The counts in the node's status stay exact.
use std::collections::HashMap;
use std::time::{Duration, Instant};

const PERIOD: Duration = Duration::from_secs(1);

/// What is rejected where: a port (or other source) and a reason, from a bounded set.
pub(crate) type Kind = (&'static str, &'static str);

#[derive(Default)]
pub(crate) struct Throttle {
    /// Per kind: when it was last logged, and how many were not logged since.
    kinds: HashMap<Kind, (Instant, u64)>,
}

impl Throttle {
    /// Whether an occurrence of `kind` may be logged at `now`, with how many were held back
    /// since the last one logged.
    pub(crate) fn admit(&mut self, kind: Kind, now: Instant) -> Option<u64> {
        match self.kinds.get_mut(&kind) {
            None => {
                self.kinds.insert(kind, (now, 0));
                Some(0)
            }
            Some((last, held)) if now.duration_since(*last) >= PERIOD => {
                let n = std::mem::take(held);
                *last = now;
                Some(n)
            }
            Some((_, held)) => {
                *held += 1;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logs_the_first_then_once_a_period_with_the_count_held_back() {
        let mut t = Throttle::default();
        let t0 = Instant::now();
        let (a, b) = (("port", "a"), ("port", "b"));
        assert_eq!(t.admit(a, t0), Some(0));
        assert_eq!(t.admit(b, t0), Some(0), "kinds are throttled apart");
        for i in 1..=5 {
            assert_eq!(t.admit(a, t0 + Duration::from_millis(100 * i)), None);
        }
        assert_eq!(t.admit(a, t0 + PERIOD), Some(5));
        assert_eq!(t.admit(a, t0 + PERIOD + Duration::from_millis(1)), None);
        assert_eq!(t.admit(a, t0 + 2 * PERIOD), Some(1));
    }
}
