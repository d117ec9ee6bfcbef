//! Lockstep replay: a node processes its inputs epoch by epoch, in stamp order, once every
//! port has passed the epoch's barrier, then forwards the barrier and acknowledges. So every
//! run of a recording, at any rate, computes the same outputs.
use crate::core::{Core, Pending};
use msg::{Ack, Barrier, Body, Sample};
use operator::{Event, Operator};
use tracing::error;
use zenoh::Wait;

/// Lockstep: releasing epochs.
impl<O: Operator> Core<O> {
    /// Processes every announced epoch whose barrier all ports have passed, in epoch order:
    /// its samples sorted by (stamp, port, arrival), ticks up to its end, then the barrier is
    /// forwarded on every output and acknowledged.
    pub(crate) fn try_release(&mut self) {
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
