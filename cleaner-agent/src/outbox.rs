//! Progress that must reach the hub: buffered while the hub is away, re-sent when it
//! comes back (with the reports sent just before it left, which it may have missed),
//! bounded. The hub drops the copies it already has by (cleaner, seq).

use std::collections::VecDeque;

use proto::Progress;

/// At most this many reports wait; beyond it the oldest are dropped and counted.
pub const MAX_PENDING: usize = 20_000;
/// Reports sent less than this long before the hub went away are sent again.
pub const RESEND_WINDOW_NS: u64 = 5_000_000_000;

#[derive(Debug, Default, Clone, serde::Serialize, serde::Deserialize)]
pub struct Outbox {
    /// Not yet sent, oldest first.
    pub pending: VecDeque<Progress>,
    /// Sent recently, with the time they were sent.
    recent: VecDeque<(u64, Progress)>,
    pub dropped: u64,
}

impl Outbox {
    pub fn push(&mut self, p: Progress) {
        self.pending.push_back(p);
        while self.pending.len() > MAX_PENDING {
            self.pending.pop_front();
            self.dropped += 1;
        }
    }

    /// The hub went away: what it may not have received is pending again, in order.
    pub fn hub_lost(&mut self) {
        while let Some((_, p)) = self.recent.pop_back() {
            self.pending.push_front(p);
        }
    }

    /// The next report to send, if any.
    pub fn next(&self) -> Option<&Progress> {
        self.pending.front()
    }

    /// The front report was sent at `now_ns`.
    pub fn sent(&mut self, now_ns: u64) {
        if let Some(p) = self.pending.pop_front() {
            self.recent.push_back((now_ns, p));
        }
        while self.recent.front().is_some_and(|(t, _)| now_ns.saturating_sub(*t) > RESEND_WINDOW_NS) {
            self.recent.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(seq: u64) -> Progress {
        Progress {
            version: proto::VERSION,
            cleaner: "c".into(),
            plan_id: 1,
            seq,
            stamp_ns: 0,
            state: proto::CleanerState::Cleaning,
            pos_map_m: [0.0; 2],
            cells_done: 0,
            cells_total: 0,
            litres_used: 0.0,
            elapsed_s: 0.0,
            cells_done_new: vec![],
        }
    }

    #[test]
    fn reports_around_an_outage_are_sent_again_in_order() {
        let s = 1_000_000_000;
        let mut o = Outbox::default();
        for seq in 1..=3 {
            o.push(p(seq));
        }
        // 1 was sent long ago, 2 and 3 just before the hub left.
        o.sent(0);
        o.sent(10 * s);
        o.sent(11 * s);
        o.push(p(4));
        o.hub_lost();
        let seqs: Vec<u64> = o.pending.iter().map(|p| p.seq).collect();
        assert_eq!(seqs, vec![2, 3, 4]);
        // A flood while away keeps the newest MAX_PENDING and counts the rest.
        for seq in 5..(5 + MAX_PENDING as u64) {
            o.push(p(seq));
        }
        assert_eq!((o.pending.len(), o.dropped), (MAX_PENDING, 3));
        assert_eq!(o.next().map(|p| p.seq), Some(5));
    }
}
