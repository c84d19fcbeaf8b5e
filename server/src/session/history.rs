//! A session's last steps, in a ring of fixed capacity that never allocates once full.

use proto::{HistoryEntry, StepStatus};

use super::depths_of;

/// One step, as the history keeps it (depths are kept beside, in one flat ring).
#[derive(Debug, Clone, Copy)]
pub(super) struct Record {
    pub(super) seq: u64,
    pub(super) status: StepStatus,
    /// The step's RMS error and V, as the law gives them: NaN with no point in view.
    pub(super) rms_px: f64,
    pub(super) lyapunov: f64,
    pub(super) twist: proto::Twist,
}

/// A fixed-capacity ring of the last steps; never allocates once full.
#[derive(Debug)]
pub(super) struct HistoryRing {
    records: Vec<Record>,
    depths: Vec<f64>,
    points: usize,
    next: usize,
}

impl HistoryRing {
    pub(super) fn new(capacity: usize, points: usize) -> Self {
        Self {
            records: Vec::with_capacity(capacity),
            depths: vec![0.0; capacity * points],
            points,
            next: 0,
        }
    }

    fn capacity(&self) -> usize {
        self.depths.len() / self.points.max(1)
    }

    pub(super) fn push(&mut self, record: Record, inverse_depths: &[f64]) {
        let slot = self.next;
        if self.records.len() < self.capacity() {
            self.records.push(record);
        } else {
            self.records[slot] = record;
        }
        self.depths[slot * self.points..(slot + 1) * self.points].copy_from_slice(inverse_depths);
        self.next = (slot + 1) % self.capacity();
    }

    /// The last `n` steps, oldest first.
    pub(super) fn last(&self, n: usize) -> Vec<HistoryEntry> {
        let len = self.records.len();
        let n = n.min(len);
        let start = if len < self.capacity() { 0 } else { self.next };
        (len - n..len)
            .map(|k| {
                let slot = (start + k) % len;
                let r = self.records[slot];
                HistoryEntry {
                    seq: r.seq,
                    status: r.status,
                    // NaN: no point was in view.
                    rms_px: Some(r.rms_px).filter(|v| !v.is_nan()),
                    lyapunov: Some(r.lyapunov).filter(|v| !v.is_nan()),
                    twist: r.twist,
                    depths: depths_of(&self.depths[slot * self.points..(slot + 1) * self.points]),
                }
            })
            .collect()
    }
}
