//! A recording played: scored against its truth channel (`eval --mcap`), or paced into the
//! robot's outputs (`--source mcap`).

use std::collections::BTreeMap;
use std::path::Path;

use super::{is_ros2, perceiver, read, write::ns, BagEvent, Keypoints};
use crate::depth::Window;
use crate::rgbd::Intrinsics;
use crate::sim::Truth;

/// `eval --mcap`: scores a sim recording against its own truth channel.
pub fn eval_mcap(
    path: &Path,
    keypoints: Keypoints,
    window: Window,
    range_m: f64,
) -> anyhow::Result<crate::eval::Figures> {
    let mut perceiver = perceiver(window, keypoints);
    let mut scorer = crate::eval::Scorer::new(range_m);
    let mut truths: BTreeMap<u64, Vec<Truth>> = BTreeMap::new();
    let mut intr: BTreeMap<u64, Intrinsics> = BTreeMap::new();
    let (mut first, mut last) = (None, 0.0f64);
    let mut bad = 0;
    let mut score = |perceiver: &mut crate::rgbd::Perceiver,
                     truths: &mut BTreeMap<u64, Vec<Truth>>,
                     intr: &mut BTreeMap<u64, Intrinsics>| {
        for o in perceiver.poll() {
            let k = ns(o.stamp_s);
            if let (Some(t), Some(i)) = (truths.remove(&k), intr.remove(&k)) {
                scorer.add(&o, &t, &i.model(o.map_from_camera));
            }
        }
    };
    read(path, keypoints, &crate::ros_source::Ros2Args::default(), &mut bad, |_, ev| {
        match ev {
            BagEvent::Transform { parent, child, t_s, m } => perceiver.tf.insert(&parent, &child, t_s, m),
            BagEvent::Truth { t_s, people } => {
                truths.insert(ns(t_s), people);
            }
            BagEvent::Frame(f) => {
                first.get_or_insert(f.stamp_s);
                last = f.stamp_s;
                intr.insert(ns(f.stamp_s), f.intrinsics);
                perceiver.push(f);
            }
        }
        score(&mut perceiver, &mut truths, &mut intr);
        Ok(())
    })?;
    perceiver.finish();
    anyhow::ensure!(first.is_some(), "{}: no complete RGB-D frame", path.display());
    let seconds = last - first.unwrap_or(last);
    let name = format!("{window:?}").to_lowercase();
    let mut fig = scorer.figures(seconds, keypoints.label(), &name, perceiver.counts);
    fig.depth_misses = perceiver.counts.depth_misses;
    if bad > 0 {
        tracing::warn!(bad, "Bad messages skipped");
    }
    Ok(fig)
}

/// A log time this far past the last one is wild, not a pause of the recording.
const MAX_GAP_NS: u64 = 3_600_000_000_000;

/// `--source mcap`: plays a recording into the robot's outputs at `speed` times recorded
/// speed (0: as fast as it goes).
///
/// Long by design: pacing, re-stamping and placing are one loop over the recording's events.
pub async fn play(
    path: &Path,
    speed: f64,
    keypoints: Keypoints,
    window: Window,
    ros: &crate::ros_source::Ros2Args,
    health: &node::Health,
    out: &mut crate::Outlet,
) -> anyhow::Result<crate::rgbd::Counts> {
    let (tx, mut rx) = tokio::sync::mpsc::channel::<(u64, BagEvent)>(16);
    let p = path.to_path_buf();
    let is_ros = is_ros2(path)?;
    let r2 = ros.clone();
    let reader = std::thread::spawn(move || {
        let mut bad = 0u64;
        let r = read(&p, keypoints, &r2, &mut bad, |t, ev| {
            tx.blocking_send((t, ev)).map_err(|_| anyhow::anyhow!("player stopped"))
        });
        (r, bad)
    });
    // A ROS 2 recording names its frames as the robot does; ours are map and base_link.
    let mut perceiver = perceiver(window, keypoints);
    if is_ros {
        perceiver = perceiver.with_frames(&ros.map_frame, &ros.base_frame);
    }
    let start = tokio::time::Instant::now();
    let (mut last_log, mut played_ns, mut time_jumps): (Option<u64>, u64, u64) = (None, 0, 0);
    let shift_s = out.sim_now_s();
    let mut first_stamp: Option<f64> = None;
    while let Some((log_ns, ev)) = rx.recv().await {
        // Static transforms hold for all time: they neither pace playback nor move stamps.
        if let BagEvent::Transform { parent, child, t_s: None, m } = &ev {
            perceiver.tf.insert(parent, child, None, *m);
            continue;
        }
        // Paced by the recording's log times; a log time more than `MAX_GAP_NS` past the
        // last one is wild (no recording pauses that long): it is counted, not waited for,
        // and the next message is paced from the last sane time.
        let gap = last_log.map_or(0, |l| log_ns.saturating_sub(l));
        if gap > MAX_GAP_NS {
            if time_jumps == 0 {
                tracing::warn!(gap_s = gap as f64 / 1e9, "A message's log time jumps ahead; not waited for");
            }
            time_jumps += 1;
        } else {
            played_ns += gap;
            last_log = Some(log_ns);
        }
        if speed > 0.0 {
            let due = std::time::Duration::from_secs_f64(played_ns as f64 / 1e9 / speed);
            tokio::time::sleep_until(start + due).await;
        }
        // Recorded stamps are moved to now, keeping their spacing.
        let s0 = *first_stamp.get_or_insert(match &ev {
            BagEvent::Transform { t_s, .. } => t_s.unwrap_or(log_ns as f64 / 1e9),
            BagEvent::Frame(f) => f.stamp_s,
            BagEvent::Truth { t_s, .. } => *t_s,
        });
        let shift = |t: f64| t - s0 + shift_s;
        match ev {
            BagEvent::Transform { parent, child, t_s, m } => perceiver.tf.insert(&parent, &child, t_s.map(shift), m),
            BagEvent::Frame(mut f) => {
                health.frame_in();
                f.stamp_s = shift(f.stamp_s);
                perceiver.push(f);
            }
            BagEvent::Truth { .. } => {}
        }
        let started = std::time::Instant::now();
        for o in perceiver.poll() {
            let pose = perceiver.map_from_base(o.stamp_s);
            out.frame(&o, pose, 0.0, started).await;
        }
        out.counts(&perceiver.counts);
    }
    perceiver.finish();
    out.counts(&perceiver.counts);
    let (r, bad) = reader.join().map_err(|_| anyhow::anyhow!("MCAP reader panicked"))?;
    health.add("bag_bad_messages", bad);
    health.add("bag_time_jumps", time_jumps);
    r?;
    Ok(perceiver.counts)
}
