//! Lockstep replay: a node processes its inputs epoch by epoch, in stamp order, once every
//! port has passed the epoch's barrier, then forwards the barrier and acknowledges. So every
//! run of a recording, at any rate, computes the same outputs.
use crate::core::{Core, Pending};
use msg::{Ack, Barrier, Body, Sample};
use operator::lock;
use operator::{Event, Operator};
use std::sync::{Arc, Mutex};
use tracing::error;
use zenoh::Wait;

/// Releases what waited for the replay's subscription once it arrives: the epochs may all
/// have come before it, and then nothing else would trigger their release.
pub(crate) fn release_once_heard<O: Operator>(core: &Arc<Mutex<Core<O>>>) -> zenoh::Result<()> {
    let listener = match &lock(core).ack {
        Some(ack) => ack.matching_listener().wait()?,
        None => return Ok(()),
    };
    let core = core.clone();
    std::thread::spawn(move || {
        while let Ok(status) = listener.recv() {
            if status.matching() {
                lock(&core).try_release();
                return;
            }
        }
    });
    Ok(())
}

/// Lockstep: releasing epochs.
impl<O: Operator> Core<O> {
    /// Processes every announced epoch whose barrier all ports have passed, in epoch order:
    /// its samples sorted by (stamp, port, arrival), ticks up to its end, then the barrier is
    /// forwarded on every output and acknowledged.
    pub(crate) fn try_release(&mut self) {
        if !self.ack_heard() {
            return;
        }
        while let Some(&clock) = self.clock_barriers.front() {
            let aligned = self
                .ports
                .iter()
                .filter(|p| !p.external)
                .all(|p| p.reached.is_some_and(|e| e >= clock.epoch));
            if !aligned {
                return;
            }
            self.clock_barriers.pop_front();
            let mut batch: Vec<Pending> = self
                .pending
                .extract_if(.., |p| p.epoch <= clock.epoch)
                .collect();
            // Stable sort: equal stamps keep port order, then arrival order on that port.
            batch.sort_by_key(|p| (p.sample.header.stamp_ns, p.port));
            for p in batch {
                self.fire_ticks_until(p.sample.header.stamp_ns);
                self.step(Event::Input {
                    port: self.ports[p.port].port,
                    sample: &p.sample,
                });
            }
            self.fire_ticks_until(clock.until_ns);
            self.header.stamp_ns = clock.until_ns;
            for i in 0..self.publishers.len() {
                self.put_barrier(i, clock);
            }
            if let Some(ack) = &self.ack {
                let doc = Ack {
                    node: self.node.clone(),
                    epoch: clock.epoch,
                    sent: self
                        .output_names
                        .iter()
                        .cloned()
                        .zip(self.seqs.iter().copied())
                        .collect(),
                };
                if let Err(e) = ack.put(doc.encode()).wait() {
                    error!("ack failed: {e}");
                }
            }
        }
    }

    /// Whether the replay's subscription to this node's acknowledgements has reached it. Until
    /// it has, nothing is released: the acknowledgement, and the outputs (the replay subscribes
    /// to those first), would be routed nowhere and the replay would wait for them forever.
    /// Zenoh can deliver a sample before a subscription sent earlier on the same link: QUIC
    /// reads each priority on its own stream, and subscriptions travel at a higher one.
    fn ack_heard(&mut self) -> bool {
        if !self.ack_heard {
            self.ack_heard = self
                .ack
                .as_ref()
                .is_some_and(|a| a.matching_status().wait().is_ok_and(|m| m.matching()));
        }
        self.ack_heard
    }

    fn put_barrier(&self, i: usize, b: Barrier) {
        let bytes = Sample {
            header: self.header.clone(),
            body: Body::Barrier(b),
        }
        .encode();
        if let Err(e) = self.publishers[i].put(bytes).wait() {
            error!("barrier publish failed: {e}");
        }
    }
}
