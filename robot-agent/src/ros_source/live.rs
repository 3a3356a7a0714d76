//! Live on Zenoh: the receive callbacks decode and pair; the newest pair waits in one slot
//! for the pose thread; its outputs go out through the robot's `Outlet`.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use ros2::Mapping;

use super::{decode, Input, Pair, Pairer, Pose, Role, Ros2Args};
use crate::depth::Window;
use crate::image::Refused;
use crate::rgbd::{Output, Perceiver};

/// What the receiving side shares with the pose thread.
struct Live {
    pairer: Pairer,
    perceiver: Perceiver,
    /// The newest pair not yet taken by the pose model, and when it was whole.
    newest: Option<(Pair, Instant)>,
    /// When each frame waiting in the perceiver for its transform had its pair whole, by
    /// stamp, oldest first (no more than the perceiver keeps waiting): a frame placed
    /// later is timed from then, not from when it was polled.
    whole_at: VecDeque<(f64, Instant)>,
    stopped: bool,
}

struct Shared {
    live: Mutex<Live>,
    wake: Condvar,
    health: Arc<node::Health>,
    warn: node::Throttle,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Live> {
        node::sync::lock(&self.live)
    }

    fn refuse(&self, topic: &str, r: &Refused) {
        self.health.reject(&format!("ros2_{}", r.reason));
        if let Some(held) = self.warn.allow() {
            tracing::warn!(topic, reason = r.reason, why = %r.why, held, "ROS 2 message refused (counted; warnings throttled)");
        }
    }

    /// One sample of `topic` (of `role`).
    fn take(&self, topic: &str, role: Role, bytes: &[u8]) {
        let input = match decode(role, bytes) {
            Ok(i) => i,
            Err(r) => return self.refuse(topic, &r),
        };
        let mut live = self.lock();
        match input {
            Input::Transforms(ts) => {
                let before = live.perceiver.tf.refused;
                for t in ts {
                    live.perceiver.tf.insert(&t.parent, &t.child, t.t_s, t.m);
                }
                for _ in before..live.perceiver.tf.refused {
                    self.health.reject("ros2_tf_frames_full");
                }
            }
            other => {
                let before = live.pairer.unpaired;
                if let Some(pair) = live.pairer.push(other) {
                    if live.newest.replace((pair, Instant::now())).is_some() {
                        self.health.add("stale_pairs", 1);
                    }
                    self.health.frame_in();
                }
                let unpaired = live.pairer.unpaired - before;
                if unpaired > 0 {
                    self.health.add("unpaired_images", unpaired);
                }
            }
        }
        drop(live);
        self.wake.notify_one();
    }
}

/// A processed frame, the robot's pose at its stamp, and when its pair was whole.
type Out = (Output, Option<Isometry3<f64>>, Instant);

/// The pose thread: the newest pair through the model, then placed and tracked; frames
/// waiting for their transform are tried again as transforms arrive.
fn pose_thread(shared: Arc<Shared>, mut pose: Pose, tx: tokio::sync::mpsc::Sender<(Vec<Out>, crate::rgbd::Counts)>) {
    loop {
        let (pair, arrived) = {
            let mut live = shared.lock();
            loop {
                if live.stopped {
                    return;
                }
                if let Some(p) = live.newest.take() {
                    break p;
                }
                // Woken by every message: frames waiting for a transform are polled then.
                live = node::sync::wait_timeout(&shared.wake, live, Duration::from_millis(100));
                let outs = poll(&mut live);
                if !outs.is_empty() {
                    let counts = live.perceiver.counts;
                    drop(live);
                    if tx.blocking_send((outs, counts)).is_err() {
                        return;
                    }
                    live = shared.lock();
                }
            }
        };
        let frame = pair.frame(&mut pose);
        let mut live = shared.lock();
        match frame {
            Ok(f) => {
                if live.whole_at.len() >= crate::rgbd::MAX_PENDING {
                    live.whole_at.pop_front();
                }
                live.whole_at.push_back((f.stamp_s, arrived));
                live.perceiver.push(f);
            }
            Err(r) => shared.refuse("pair", &r),
        }
        let outs = poll(&mut live);
        let counts = live.perceiver.counts;
        drop(live);
        if tx.blocking_send((outs, counts)).is_err() {
            return;
        }
    }
}

/// The frames placed by now, each with the robot's pose and when its pair was whole.
fn poll(live: &mut Live) -> Vec<Out> {
    let outs = live.perceiver.poll();
    outs.into_iter()
        .map(|o| {
            let pose = live.perceiver.map_from_base(o.stamp_s);
            // Frames come out in order; those before this one were given up.
            while live.whole_at.front().is_some_and(|&(s, _)| s < o.stamp_s) {
                live.whole_at.pop_front();
            }
            let arrived = match live.whole_at.front() {
                Some(&(s, t)) if s == o.stamp_s => {
                    live.whole_at.pop_front();
                    t
                }
                _ => Instant::now(),
            };
            (o, pose, arrived)
        })
        .collect()
}

/// What keeps the robot's topics coming: the subscriptions and their graph tokens.
struct Subscriptions {
    _plain: Vec<zenoh::pubsub::Subscriber<()>>,
    _advanced: Vec<zenoh_ext::AdvancedSubscriber<()>>,
    _tokens: Vec<zenoh::liveliness::LivelinessToken>,
    _node: Option<ros2::Node>,
    count: usize,
}

impl Subscriptions {
    /// Every topic of `args` into `shared`; with rmw_zenoh keys, the node and its
    /// subscriptions in the ROS 2 graph too, so `ros2 node list` on the robot sees us.
    async fn declare(
        session: &zenoh::Session,
        args: &Ros2Args,
        robot: &str,
        shared: &Arc<Shared>,
    ) -> anyhow::Result<Subscriptions> {
        let node = match args.mapping.domain_id() {
            Some(d) => {
                Some(ros2::Node::declare(session, d, "", &format!("proxemap_{}", robot.replace('-', "_"))).await?)
            }
            None => None,
        };
        let keys_carry_type = matches!(args.mapping, Mapping::RmwZenoh { .. });
        let mut out =
            Subscriptions { _plain: Vec::new(), _advanced: Vec::new(), _tokens: Vec::new(), _node: None, count: 0 };
        for (topic, role) in args.topics.subscriptions(keys_carry_type) {
            let ty = role.ros_type();
            let key = args.mapping.subscribe_key(&topic, &ty)?;
            let (sh, t) = (shared.clone(), topic.clone());
            let handler = move |s: zenoh::sample::Sample| sh.take(&t, role, &s.payload().to_bytes());
            let failed = |e: zenoh::Error| anyhow::anyhow!("subscribing to {key}: {e}");
            if role == Role::TfStatic {
                // Transient local: a late joiner still gets the robot's static transforms,
                // from the publishers' caches (rmw_zenoh's transient-local publishers).
                use zenoh_ext::{AdvancedSubscriberBuilderExt, HistoryConfig};
                let history = HistoryConfig::default().detect_late_publishers();
                let s = session.declare_subscriber(key.clone()).callback(handler).advanced().history(history).await;
                out._advanced.push(s.map_err(failed)?);
            } else {
                out._plain.push(session.declare_subscriber(key.clone()).callback(handler).await.map_err(failed)?);
            }
            if let Some(n) = &node {
                let qos = if role == Role::TfStatic { ros2::Qos::LATCHED } else { ros2::Qos::STREAM };
                let tk = n.endpoint_key(n.next_entity(), "MS", &topic, &ty, &qos.token());
                out._tokens.push(session.liveliness().declare_token(tk).await.map_err(|e| anyhow::anyhow!("{e}"))?);
            }
            out.count += 1;
            tracing::info!(%topic, ?role, %key, "Subscribed");
        }
        out._node = node;
        Ok(out)
    }
}

/// Tells the pose thread to stop when dropped (the run's future is dropped at shutdown).
struct Stop(Arc<Shared>);

impl Drop for Stop {
    fn drop(&mut self) {
        self.0.lock().stopped = true;
        self.0.wake.notify_all();
    }
}

/// `--source ros2`: subscribes to the robot's topics on `session` and publishes its
/// people through `out` until stopped.
pub async fn run(
    session: &zenoh::Session,
    args: &Ros2Args,
    robot: &str,
    window: Window,
    health: &Arc<node::Health>,
    out: &mut crate::Outlet,
) -> anyhow::Result<()> {
    let pose = Pose::open()?;
    let perceiver =
        crate::bag::perceiver(window, crate::bag::Keypoints::Pose).with_frames(&args.map_frame, &args.base_frame);
    let shared = Arc::new(Shared {
        live: Mutex::new(Live {
            pairer: Pairer::new(args.pair_tolerance),
            perceiver,
            newest: None,
            whole_at: VecDeque::new(),
            stopped: false,
        }),
        wake: Condvar::new(),
        health: health.clone(),
        warn: node::Throttle::new(),
    });
    let subs = Subscriptions::declare(session, args, robot, &shared).await?;
    // Ready: every subscription is declared (a supervisor or test may wait for this).
    health.set("ros2_subscriptions", subs.count as u64);
    let (tx, mut rx) = tokio::sync::mpsc::channel(4);
    let sh = shared.clone();
    let thread = std::thread::Builder::new().name("ros2-pose".into()).spawn(move || pose_thread(sh, pose, tx))?;
    let _stop = Stop(shared.clone());
    while let Some((outs, counts)) = rx.recv().await {
        for (o, pose, arrived) in outs {
            out.frame(&o, pose, 0.0, arrived).await;
        }
        out.counts(&counts);
    }
    drop(subs);
    thread.join().map_err(|_| anyhow::anyhow!("the ROS 2 pose thread panicked"))?;
    anyhow::bail!("the ROS 2 pose thread stopped")
}
