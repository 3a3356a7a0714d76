//! Asking a site's history over Zenoh when more than one peer may answer: the site's hub
//! (its embedded store, with the minute and grid step still open) and head office's
//! Zenoh storage (what the hub has published: closed minutes and steps only) both hold
//! `proxemap/<site>/history/**`. They hold parts of the same aggregates, so the answer
//! that holds the most is the one to show; the first to arrive may be the storage's
//! smaller one (or an empty one, seconds after a minute closed).

use std::time::Duration;

use proto::{Heatmap, Limits, StatsHistory, ZonesHistory};

/// How a history answer that holds nothing for the range begins (a reply error: "no
/// heatmap history stored in ..."), written by the hub's queryable and read here.
pub const HOLDS_NOTHING: &str = "no ";

/// How much of a range an answer holds (answers to one selector are compared).
pub trait Held {
    fn held(&self) -> f64;
}

impl Held for StatsHistory {
    /// Seconds sampled over its minutes.
    fn held(&self) -> f64 {
        self.minutes.iter().map(|m| f64::from(m.seconds)).sum()
    }
}

impl Held for ZonesHistory {
    fn held(&self) -> f64 {
        self.seconds as f64
    }
}

impl Held for Heatmap {
    /// The grid summed over the range: every cell only grows with the steps it covers.
    fn held(&self) -> f64 {
        self.cells.iter().map(|&c| f64::from(c)).sum()
    }
}

/// Every answer to `selector` within `timeout`, and the one holding the most: `Ok(None)`
/// when nobody answered or every answer said it holds nothing (a reply error starting
/// with [`HOLDS_NOTHING`]). A refusal (a range the hub will not read) or an answer that does not
/// decode is given only when no other peer gave a good answer: one bad peer does not hide
/// a good one.
pub async fn most_held<T: serde::de::DeserializeOwned + proto::Validate + Held>(
    session: &zenoh::Session,
    selector: &str,
    timeout: Duration,
) -> Result<Option<T>, String> {
    // Every answer, not Zenoh's latest per key: they come on the same key.
    let replies = session
        .get(selector)
        .consolidation(zenoh::query::ConsolidationMode::None)
        .timeout(timeout)
        .await
        .map_err(|e| format!("asking {selector}: {e}"))?;
    let (mut best, mut refused): (Option<T>, Option<String>) = (None, None);
    while let Ok(reply) = replies.recv_async().await {
        match reply.result() {
            Ok(sample) => match node::decode_bytes::<T>(sample.payload(), sample.encoding(), &Limits::default()) {
                Ok(t) => {
                    if best.as_ref().is_none_or(|b| t.held() > b.held()) {
                        best = Some(t);
                    }
                }
                Err(e) => {
                    tracing::warn!(selector, replier = ?reply.replier_id(), error = %e, "A history answer that does not decode");
                    refused = Some(format!("{selector}: a bad answer: {e}"));
                }
            },
            Err(e) => {
                let why = e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default();
                if !why.starts_with(HOLDS_NOTHING) {
                    refused = Some(format!("{selector}: {why}"));
                }
            }
        }
    }
    match (best, refused) {
        (Some(b), _) => Ok(Some(b)),
        (None, Some(why)) => Err(why),
        (None, None) => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use zenoh::bytes::Encoding;

    fn zones(seconds: u64) -> ZonesHistory {
        ZonesHistory {
            version: proto::VERSION,
            site: "fc".into(),
            from_ns: 0,
            to_ns: 1,
            seconds,
            zones: vec![],
            lines: vec![],
        }
    }

    /// A queryable on `key` answering `what` to every query.
    async fn peer(s: &zenoh::Session, key: &'static str, what: Result<Option<ZonesHistory>, &'static str>) {
        let q = s.declare_queryable(key).await.expect("queryable");
        tokio::spawn(async move {
            while let Ok(query) = q.recv_async().await {
                match &what {
                    Ok(Some(z)) => node::reply(&query, key, z).await,
                    // An answer that is not one: it does not decode.
                    Ok(None) => {
                        let _ = query.reply(key, "{not json").encoding(Encoding::APPLICATION_JSON).await;
                    }
                    Err(why) => {
                        let _ = query.reply_err(*why).await;
                    }
                }
            }
        });
    }

    /// The storage's smaller answer, the hub's fuller one and a broken one: the fuller one
    /// is shown whichever came first; a broken answer alone is an error, and peers that
    /// hold nothing give nothing.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn the_fullest_answer_wins_and_a_bad_one_hides_no_good_one() {
        let s = crate::history::loopback_peer(None).await;
        let t = Duration::from_secs(3);
        peer(&s, "h/a", Ok(Some(zones(60)))).await;
        peer(&s, "h/a", Ok(Some(zones(75)))).await;
        peer(&s, "h/a", Ok(None)).await;
        peer(&s, "h/a", Err("no zones history stored in ..")).await;
        let got = most_held::<ZonesHistory>(&s, "h/a", t).await.expect("an answer");
        assert_eq!(got.map(|z| z.seconds), Some(75));

        peer(&s, "h/b", Ok(None)).await;
        let e = most_held::<ZonesHistory>(&s, "h/b", t).await.expect_err("only a broken answer");
        assert!(e.contains("a bad answer"), "{e}");

        peer(&s, "h/c", Err("no zones history stored in ..")).await;
        assert!(most_held::<ZonesHistory>(&s, "h/c", t).await.expect("no error").is_none());
        assert!(most_held::<ZonesHistory>(&s, "h/nobody", t).await.expect("no error").is_none());

        peer(&s, "h/d", Err("history store: read failed")).await;
        peer(&s, "h/d", Ok(Some(zones(5)))).await;
        assert_eq!(most_held::<ZonesHistory>(&s, "h/d", t).await.expect("the good one").map(|z| z.seconds), Some(5));
    }
}
