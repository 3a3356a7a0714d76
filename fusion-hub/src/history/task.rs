//! The history's process side: the writer (closed records off the hub's lock into the
//! store, every second) and the queryables on `keys::history`.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use node::Health;
use site::Site;
use tokio::task::JoinHandle;
use zenoh::query::Query;

use super::store::{Skipped, Store};
use super::{query, Closed, MAX_PENDING};
use crate::hub::{lock, Shared};
use crate::state::Family;

const NS: u64 = 1_000_000_000;
/// How often closed records are written.
const WRITE_EVERY: Duration = Duration::from_secs(1);

/// Moves closed minutes and grid steps from the hub's state into the store.
pub(crate) struct Writer {
    pub(crate) hub: Shared,
    pub(crate) store: Arc<Store>,
    pub(crate) health: Arc<Health>,
    pub(crate) retention_s: u64,
    /// The grid's width in cells.
    pub(crate) width: usize,
    /// Where what closes is published for a storage away from the site
    /// (`keys::history_records`), with the site and grid it is of.
    pub(crate) records: Option<Arc<Records>>,
}

/// The history records' Zenoh priority: above `Data`, where everything else the hub and
/// its peers publish goes.
pub(crate) const RECORDS_PRIORITY: zenoh::qos::Priority = zenoh::qos::Priority::DataHigh;

/// The publisher of the history records, and what a record says of the site.
pub(crate) struct Records {
    pub(crate) publisher: zenoh::pubsub::Publisher<'static>,
    pub(crate) site: String,
    pub(crate) geom: site::GridGeometry,
    /// How many times the records lost their last subscriber, as Zenoh tells it: a link
    /// that goes and comes back between two looks still counts.
    lapses: Arc<AtomicU64>,
}

impl Records {
    /// Declares the publisher on `keys::history_records(site)`. `Drop`: a congested link
    /// to head office must never hold up the hub's own store. At `RECORDS_PRIORITY`, a
    /// class of its own: Zenoh queues each class apart on every link, so the hub's state
    /// streams and the frames filling the data queue never crowd a record out; a record
    /// is lost only with the link (which the re-send after a lapse covers).
    pub(crate) async fn declare(
        session: &zenoh::Session,
        site: &str,
        geom: site::GridGeometry,
    ) -> anyhow::Result<Records> {
        let key = proto::keys::history_records(site);
        let publisher =
            node::publisher_at(session, &key, zenoh::qos::CongestionControl::Drop, RECORDS_PRIORITY).await?;
        let lapses = Arc::new(AtomicU64::new(0));
        let count = lapses.clone();
        publisher
            .matching_listener()
            .callback(move |m| {
                if !m.matching() {
                    count.fetch_add(1, Ordering::Relaxed);
                }
            })
            .background()
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        Ok(Records { publisher, site: site.to_string(), geom, lapses })
    }

    /// Publishes what just closed.
    pub(crate) async fn publish(&self, parts: &[Closed], step_s: u64, health: &Health) {
        self.put(parts, step_s, false, "history_published", health).await;
    }

    async fn put(&self, parts: &[Closed], step_s: u64, replace: bool, counter: &str, health: &Health) {
        let record = super::record(&self.site, step_s, &self.geom, replace, parts);
        match self.publisher.put(proto::encode(&record, proto::Format::Postcard)).await {
            Ok(()) => health.add(counter, parts.len() as u64),
            Err(error) => {
                tracing::debug!(%error, "History record not published");
                health.add("history_publish_errors", 1);
            }
        }
    }

    /// Whether anybody (a head-office storage) is subscribed to the records now.
    async fn heard(&self) -> bool {
        self.publisher.matching_status().await.map(|m| m.matching()).unwrap_or(true)
    }
}

/// History sent again after it was published to nobody (the link to head office was
/// down): once somebody is subscribed again, the hub's stored minutes and steps from the
/// first one lost are sent as `replace` records, a span at a time.
///
/// A link that dies without a word (a cable pulled, a router's host gone) still looks
/// subscribed until Zenoh's lease on it runs out, and what is published in that blind spot
/// is lost on it. So the parts published in the last [`UNSEEN`] are remembered, and when
/// the subscription is seen gone they count as lost too.
#[derive(Debug, Default)]
struct Resend {
    /// The earliest start of the parts published while nobody was subscribed.
    lost_from_s: Option<u64>,
    /// Starts still to send again: `[from, to)`.
    todo: Option<(u64, u64)>,
    /// `Records::lapses` at the last look.
    lapses: u64,
    /// When each round's parts were published while somebody looked subscribed, and
    /// their earliest start, for the last [`UNSEEN`].
    recent: VecDeque<(Instant, u64)>,
}

/// How long a dead link may still look subscribed: Zenoh's link lease (10 s by default,
/// and in the deploy configurations), the router's withdrawal of the subscription after it,
/// and a margin. Sending a little again costs nothing (`replace`).
const UNSEEN: Duration = Duration::from_secs(30);

impl Resend {
    /// Takes the subscription's state as seen now: whether it is there, and how many
    /// times it was lost so far (`Records::lapses`); `fresh_from_s` is the earliest start
    /// of the parts about to be published, if any.
    fn look(&mut self, heard: bool, lapses: u64, fresh_from_s: Option<u64>, now: Instant) -> Look {
        while self.recent.front().is_some_and(|(t, _)| now.duration_since(*t) > UNSEEN) {
            self.recent.pop_front();
        }
        // Zenoh reports every loss of the last subscriber, so a loss is counted once
        // whether the look that sees it finds the subscriber gone or already back.
        let gone = std::mem::replace(&mut self.lapses, lapses) != lapses;
        let mut lost = None;
        if gone {
            lost = self.recent.drain(..).map(|(_, s)| s).min();
        }
        if let Some(first) = fresh_from_s {
            if heard {
                self.recent.push_back((now, first));
            } else {
                lost = Some(lost.map_or(first, |l: u64| l.min(first)));
            }
        }
        if let Some(l) = lost {
            self.lost_from_s = Some(self.lost_from_s.map_or(l, |f| f.min(l)));
        }
        Look { gone, unheard: fresh_from_s.is_some() && !heard }
    }
}

/// What [`Resend::look`] saw.
struct Look {
    /// The subscription was lost since the last look (it may be back already).
    gone: bool,
    /// The parts about to be published go to nobody.
    unheard: bool,
}

/// Grid cells sent again per round at most (both families): 16 MB of cells a second.
const RESEND_CELLS: u64 = 4_000_000;

/// The start of the minute or step holding second `t`, whichever is earlier.
fn resend_from(t: u64, step_s: u64) -> u64 {
    (t - t % 60).min(t - t % step_s.max(1))
}

impl Writer {
    pub(crate) fn spawn(self) -> JoinHandle<()> {
        tokio::spawn(async move {
            // Records a failed write keeps for the next round (at most `MAX_PENDING`).
            let mut pending: Vec<Closed> = Vec::new();
            let mut resend = Resend::default();
            loop {
                tokio::time::sleep(WRITE_EVERY).await;
                if let Some((now_s, step_s)) = self.round(&mut pending, &mut resend).await {
                    self.resend(&mut resend, now_s, step_s).await;
                }
            }
        })
    }

    /// Takes what closed, publishes it and writes it; the hub's second and grid step.
    async fn round(&self, pending: &mut Vec<Closed>, resend: &mut Resend) -> Option<(u64, u64)> {
        let (fresh, now_ns, step_s) = {
            let mut h = lock(&self.hub);
            self.health.set("history_dropped", h.state.history.dropped);
            (h.state.history.take(), h.state.now_ns, h.state.history.step_s())
        };
        if let Some(records) = &self.records {
            let heard = records.heard().await;
            self.health.set("history_heard", u64::from(heard));
            let lapses = records.lapses.load(Ordering::Relaxed);
            let look = resend.look(heard, lapses, fresh.iter().map(Closed::start_s).min(), Instant::now());
            if look.gone {
                self.health.add("history_unsubscribed", 1);
                tracing::warn!(heard, "History records lost their subscriber: what it may have missed goes again");
            }
            if look.unheard {
                self.health.add("history_published_unheard", fresh.len() as u64);
            }
            if !fresh.is_empty() {
                records.publish(&fresh, step_s, &self.health).await;
            }
        }
        pending.extend(fresh);
        let now = Some((now_ns / NS, step_s));
        if pending.is_empty() {
            return now;
        }
        let batch = std::mem::take(pending);
        let (store, keep_from, width) = (self.store.clone(), keep_from_s(now_ns, self.retention_s), self.width);
        let hub = self.hub.clone();
        let done = tokio::task::spawn_blocking(move || {
            let _gate = store.gate();
            let r = store.write(&batch, width, keep_from);
            // What a failed write keeps for the next round is still unwritten.
            let over = batch.len().saturating_sub(MAX_PENDING);
            lock(&hub).state.history.written(if r.is_ok() { &[] } else { &batch[over..] });
            (batch, r, store.bytes())
        })
        .await;
        match done {
            Ok((batch, Ok(replaced), bytes)) => {
                self.health.add("history_written", batch.len() as u64);
                self.health.add("history_unreadable", replaced);
                self.health.set("history_bytes", bytes);
            }
            Ok((batch, Err(error), _)) => {
                tracing::warn!(error = %format!("{error:#}"), records = batch.len(), "History not written: will retry");
                self.health.add("history_write_errors", 1);
                let over = batch.len().saturating_sub(MAX_PENDING);
                self.health.add("history_dropped_unwritten", over as u64);
                pending.extend(batch.into_iter().skip(over));
            }
            Err(error) => {
                tracing::error!(%error, "History writer panicked");
                self.health.add("history_write_errors", 1);
            }
        }
        now
    }

    /// Once the records are heard again after some were published to nobody, sends the
    /// stored history from the first one lost again (`Resend`), a span a round.
    async fn resend(&self, r: &mut Resend, now_s: u64, step_s: u64) {
        let Some(records) = &self.records else { return };
        if (r.lost_from_s.is_none() && r.todo.is_none()) || !records.heard().await {
            return;
        }
        if let Some(lost) = r.lost_from_s.take() {
            let from = resend_from(lost, step_s);
            let from = r.todo.map_or(from, |(f, _)| f.min(from));
            r.todo = Some((from, now_s.max(from + 1)));
            tracing::info!(from_s = from, "History records heard again: sending what nobody heard");
        }
        let Some((from, to)) = r.todo else { return };
        // A span of as many grid steps as `RESEND_CELLS` holds (one at least).
        let steps = (RESEND_CELLS / (2 * records.geom.len().max(1) as u64)).max(1);
        let end = (from + steps * step_s.max(60)).min(to);
        let store = self.store.clone();
        let read = tokio::task::spawn_blocking(move || -> anyhow::Result<Vec<Closed>> {
            let (minutes, _) = store.minutes(from, end)?;
            let mut parts: Vec<Closed> = minutes
                .into_iter()
                .map(|(start_s, m)| Closed::Minute { start_s, zones: m.zones, lines: m.lines, agg: Box::new(m.agg) })
                .collect();
            for family in [Family::Heat, Family::Risk] {
                parts.extend(store.steps(family, from, end)?.0);
            }
            Ok(parts)
        })
        .await;
        match read {
            Ok(Ok(parts)) => {
                if !parts.is_empty() {
                    records.put(&parts, step_s, true, "history_resent", &self.health).await;
                }
                r.todo = (end < to).then_some((end, to));
            }
            Ok(Err(error)) => {
                tracing::warn!(error = %format!("{error:#}"), "History not read to send again: will retry");
                self.health.add("history_read_errors", 1);
            }
            Err(error) => tracing::error!(%error, "History re-send panicked"),
        }
    }
}

fn keep_from_s(now_ns: u64, retention_s: u64) -> u64 {
    (now_ns / NS).saturating_sub(retention_s)
}

/// What is left at shutdown: the open minute and steps closed, with what closed before
/// the writer took it.
pub(crate) struct Left {
    pub(crate) records: Vec<Closed>,
    now_ns: u64,
    width: usize,
    pub(crate) step_s: u64,
}

/// At shutdown: closes the open minute and steps, so a short run leaves its history too.
pub(crate) fn close_all(hub: &Shared) -> Left {
    let mut h = lock(hub);
    h.state.history.flush();
    let (now_ns, width, step_s) = (h.state.now_ns, h.state.geom.width as usize, h.state.history.step_s());
    Left { records: h.state.history.take(), now_ns, width, step_s }
}

/// Writes what `close_all` left. Blocking.
pub(crate) fn flush(left: &Left, store: &Store, retention_s: u64) -> anyhow::Result<usize> {
    store.write(&left.records, left.width, keep_from_s(left.now_ns, retention_s))?;
    Ok(left.records.len())
}

/// What one history answer is.
enum Answer {
    Stats(proto::StatsHistory),
    Zones(proto::ZonesHistory),
    Map(Option<proto::Heatmap>),
}

/// Answers one query on the history key `key` of family `what` (one of `keys::HISTORY`).
pub(crate) async fn answer(
    query: &Query,
    key: &str,
    what: &'static str,
    hub: &Shared,
    site: &Site,
    store: Arc<Store>,
    health: &Health,
) {
    let grids = matches!(what, "heatmap" | "risk");
    let (now_ns, step_s) = {
        let h = lock(hub);
        (h.state.now_ns, h.state.history.step_s())
    };
    let span = match query::span(query.parameters().get("_time"), now_ns) {
        Ok(s) => s,
        Err(why) => {
            health.reject("history_bad_time");
            if let Err(error) = query.reply_err(why).await {
                tracing::debug!(%key, %error, "Error reply not sent");
            }
            return;
        }
    };
    let (site_id, geom, hub) = (site.id().to_string(), site.grid, hub.clone());
    let read = tokio::task::spawn_blocking(move || -> anyhow::Result<(Answer, Skipped)> {
        // What is unwritten and what is stored, seen at one moment (no write between).
        let _gate = store.gate();
        let unwritten = lock(&hub).state.history.unwritten(grids);
        Ok(match what {
            "stats" => {
                let (a, s) = query::stats(&store, &site_id, span, &unwritten)?;
                (Answer::Stats(a), s)
            }
            "zones" => {
                let (a, s) = query::zones(&store, &site_id, span, &unwritten)?;
                (Answer::Zones(a), s)
            }
            _ => {
                let family = Family::parse(what).unwrap_or(Family::Heat);
                let (a, s) = query::grid(&store, family, span, &geom, step_s, &unwritten)?;
                (Answer::Map(a), s)
            }
        })
    })
    .await;
    let (answer, skipped) = match read {
        Ok(Ok(x)) => x,
        Ok(Err(error)) => {
            health.add("history_read_errors", 1);
            let _ = query.reply_err(format!("history store: {error:#}")).await;
            return;
        }
        Err(error) => {
            health.add("history_read_errors", 1);
            tracing::error!(%error, "History read panicked");
            return;
        }
    };
    health.add("history_unreadable", skipped.unreadable);
    health.add("history_other_grid", skipped.other_grid);
    health.add("history_queries", 1);
    match answer {
        Answer::Stats(a) => node::reply(query, key, &a).await,
        Answer::Zones(a) => node::reply(query, key, &a).await,
        Answer::Map(None) => {
            let why = format!(
                "{}{what} history stored in {}..{}",
                super::ask::HOLDS_NOTHING,
                query::rfc3339(span.from_ns),
                query::rfc3339(span.to_ns)
            );
            let _ = query.reply_err(why).await;
        }
        Answer::Map(Some(map)) => crate::queries::reply_map(query, key, site, &map).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: Duration = Duration::from_secs(1);

    /// A receiver too slow for the hub's other traffic (its callback holds the link up):
    /// the data queue to it fills and drops, but every record arrives, on a queue of its
    /// own. (With the records at `Data` priority this loses records.)
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn records_get_through_a_link_congested_with_other_data() {
        let hub = crate::history::loopback_peer(None).await;
        let ep = hub.info().locators().await.first().map(|l| l.to_string()).expect("a locator");
        let far = crate::history::loopback_peer(Some(&ep)).await;
        let (got, flood_got) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicU64::new(0)));
        let g = got.clone();
        let _records = far
            .declare_subscriber(proto::keys::history_records("t"))
            .callback(move |_| {
                g.fetch_add(1, Ordering::Relaxed);
            })
            .await
            .expect("subscriber");
        let f = flood_got.clone();
        let _flood = far
            .declare_subscriber("t/flood")
            .callback(move |_| {
                f.fetch_add(1, Ordering::Relaxed);
                std::thread::sleep(Duration::from_millis(5));
            })
            .await
            .expect("subscriber");
        let geom = site::GridGeometry { origin_m: [0.0, 0.0], resolution_m: 0.1, width: 10, height: 10 };
        let records = Records::declare(&hub, "t", geom).await.expect("records");
        let flood = node::publisher(&hub, "t/flood", zenoh::qos::CongestionControl::Drop).await.expect("flood");
        while !records.heard().await || !flood.matching_status().await.expect("status").matching() {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let s = stop.clone();
        let flooding = tokio::spawn(async move {
            let mut sent = 0u64;
            while !s.load(Ordering::Relaxed) {
                flood.put(vec![7u8; 64 * 1024]).await.expect("put");
                sent += 1;
                if sent.is_multiple_of(64) {
                    tokio::task::yield_now().await;
                }
            }
            sent
        });
        const RECORDS: u64 = 20;
        for n in 0..RECORDS {
            tokio::time::sleep(Duration::from_millis(100)).await;
            records.publisher.put(n.to_le_bytes().to_vec()).await.expect("put");
        }
        stop.store(true, Ordering::Relaxed);
        let flood_sent = flooding.await.expect("flood task");
        let until = Instant::now() + Duration::from_secs(20);
        while got.load(Ordering::Relaxed) < RECORDS && Instant::now() < until {
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let (got, flood_got) = (got.load(Ordering::Relaxed), flood_got.load(Ordering::Relaxed));
        assert!(
            flood_got < flood_sent / 2,
            "the link was not congested: {flood_got} of {flood_sent} flood samples arrived"
        );
        assert_eq!(
            got, RECORDS,
            "records lost on a congested link ({flood_got} of {flood_sent} flood samples arrived)"
        );
    }

    #[test]
    fn what_was_published_in_the_blind_spot_before_a_dead_link_was_seen_goes_again() {
        let t0 = Instant::now();
        let mut r = Resend::default();
        // Heard: the minute starting at 600 s goes out, and 40 s later the one at 660.
        assert!(!r.look(true, 0, Some(600), t0).gone);
        assert!(!r.look(true, 0, Some(660), t0 + 40 * S).gone);
        assert_eq!(r.lost_from_s, None);
        // 12 s on, the subscription is seen gone: the minute at 660 may have died on the
        // link; the one at 600 went out 52 s ago, long before the link could have died
        // unseen.
        let look = r.look(false, 1, None, t0 + 52 * S);
        assert!(look.gone && !look.unheard);
        assert_eq!(r.lost_from_s, Some(660));
        // Published to nobody: lost as well, and the earliest loss is kept.
        let look = r.look(false, 1, Some(720), t0 + 60 * S);
        assert!(!look.gone && look.unheard);
        assert_eq!(r.lost_from_s, Some(660));
    }

    #[test]
    fn a_subscriber_lost_and_back_between_two_looks_still_counts() {
        let t0 = Instant::now();
        let mut r = Resend::default();
        r.look(true, 0, Some(600), t0);
        // Heard at both looks, but Zenoh told of a loss in between.
        let look = r.look(true, 1, Some(660), t0 + S);
        assert!(look.gone && !look.unheard);
        assert_eq!(r.lost_from_s, Some(600));
        // The minute published after the look is not taken for lost; nor is anything at
        // a look with no new loss.
        r.lost_from_s = None;
        assert!(!r.look(true, 1, None, t0 + 2 * S).gone);
        assert_eq!(r.lost_from_s, None);
    }

    #[test]
    fn a_hub_that_starts_with_nobody_subscribed_loses_only_what_it_publishes() {
        let t0 = Instant::now();
        let mut r = Resend::default();
        assert!(!r.look(false, 0, None, t0).gone);
        assert_eq!(r.lost_from_s, None);
        r.look(false, 0, Some(600), t0 + S);
        assert_eq!(r.lost_from_s, Some(600));
    }
}
