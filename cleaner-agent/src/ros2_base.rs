//! `--base ros2`: the plan carried out by a real ROS 2 base over Zenoh (rmw_zenoh or
//! zenoh-bridge-ros2dds keys, the `ros2` crate's wire):
//!
//! - the plan's steps go to Nav2's controller server as one `nav2_msgs/action/FollowPath`
//!   goal (`<action>/_action/send_goal`; the result from `get_result`, a revised plan
//!   cancels it with `cancel_goal`; feedback and status are read);
//! - `nav2_msgs/msg/SpeedLimit` (absolute, m/s) on the speed-limit topic: the speed the
//!   stretch just ahead needs (a sprayed cell must take its dwell);
//! - the spray command on its topic, `std_msgs/msg/Float32MultiArray`, litres per minute
//!   per section, every tick (20 Hz), from the [`Meter`]: each section's flow follows the
//!   need under it and the speed the base really makes;
//! - the base's pose from `/tf` and `/tf_static` (`map -> base`, through `odom` or any
//!   chain), newest first.
//!
//! Progress reports only the cells whose metered dose reached their need. A goal
//! rejected, aborted or cancelled ends the plan with its other cells unreported: the final
//! report says `Done` with fewer cells than planned, and the hub takes them back.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use ros2::action::{ActionClient, FollowPath, GoalError};
use ros2::msg::{
    Float32MultiArray, FollowPathGoal, FollowPathResult, GetResultResponse, GoalStatus, Header, MultiArrayDimension,
    MultiArrayLayout, Path, Point, Pose, PoseStamped, Quaternion, SpeedLimit, TfMessage, Time, Uuid,
};
use ros2::service::CallError;
use ros2::tf::TfBuffer;
use ros2::{Mapping, Publisher, Qos};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::pubsub::Subscriber;

use crate::executor::Executor;
use crate::meter::{Meter, Nozzle};
use crate::puller::Offer;

/// The ROS 2 side of a base: how its topics are keyed, their names, its frames, and
/// which of Nav2's plugins follow the path (empty: the controller server's default).
#[derive(Debug, Clone, PartialEq)]
pub struct RosConfig {
    pub mapping: Mapping,
    pub follow_path: String,
    pub speed_limit: String,
    pub spray: String,
    pub tf: String,
    pub tf_static: String,
    pub map_frame: String,
    pub base_frame: String,
    pub controller_id: String,
    pub goal_checker_id: String,
    pub progress_checker_id: String,
}

/// The spray command and the speed limit go out this often.
const TICK: Duration = Duration::from_millis(50);
/// A pose older than this (by its stamp, against the wall clock) is not used: no spray.
const POSE_MAX_AGE_S: f64 = 1.0;
/// How long a send-goal or cancel call waits for the server.
const CALL: Duration = Duration::from_secs(10);
/// How long the result call waits: a plan is minutes long (`max_plan_s`), a long margin.
const RESULT: Duration = Duration::from_secs(6 * 3600);
/// After the status topic says a goal ended, how long to wait for its result.
const RESULT_GRACE: Duration = Duration::from_secs(3);
/// The speed limit is sent again at least this often, and whenever it changes by 2 %.
const LIMIT_EVERY: Duration = Duration::from_secs(1);
/// Steps ahead whose speed the limit holds (braking into a slow cell).
const LIMIT_AHEAD: usize = 3;
/// How long a spray command takes from being sent to acting on the floor (its trip to
/// the base, the valve). A command acts where the base is then: the measured pose moved
/// on by its age plus this, along the measured motion.
const SPRAY_LATENCY_S: f64 = 0.01;
/// A pose is moved on by at most this much (a stale one is not flown far).
const MAX_EXTRAPOLATION_S: f64 = 0.3;

/// `pose` moved on `dt_s` at `speed` along its heading.
fn ahead(pose: [f64; 3], speed: f64, dt_s: f64) -> [f64; 3] {
    let d = speed * dt_s.clamp(0.0, MAX_EXTRAPOLATION_S);
    [pose[0] + d * pose[2].cos(), pose[1] + d * pose[2].sin(), pose[2]]
}

pub struct RosBase {
    cfg: RosConfig,
    action: Arc<ActionClient<FollowPath>>,
    speed: Publisher,
    spray: Publisher,
    tf: Arc<Mutex<TfBuffer>>,
    tf_malformed: Arc<AtomicU64>,
    _subscribers: Vec<Subscriber<()>>,
    _node: Option<ros2::Node>,
}

/// `--base ros2`'s ROS node name for cleaner `id`: `proxemap_cleaner_<id>`, `-` as `_`.
fn node_name(id: &str) -> String {
    format!("proxemap_cleaner_{}", id.replace(|c: char| !c.is_ascii_alphanumeric(), "_"))
}

impl RosBase {
    pub async fn declare(session: &zenoh::Session, cfg: RosConfig, id: &str) -> anyhow::Result<RosBase> {
        let node = match cfg.mapping.domain_id() {
            Some(d) => Some(ros2::Node::declare(session, d, "", &node_name(id)).await?),
            None => None,
        };
        let action = ActionClient::declare(session, &cfg.mapping, node.as_ref(), &cfg.follow_path).await?;
        let speed = Publisher::declare(
            session,
            &cfg.mapping,
            node.as_ref(),
            &cfg.speed_limit,
            ros2::types::SPEED_LIMIT,
            Qos::STREAM,
        )
        .await?;
        let spray = Publisher::declare(
            session,
            &cfg.mapping,
            node.as_ref(),
            &cfg.spray,
            ros2::types::FLOAT32_MULTI_ARRAY,
            Qos::STREAM,
        )
        .await?;
        let tf = Arc::new(Mutex::new(TfBuffer::new(0.5, 10.0)));
        let tf_malformed = Arc::new(AtomicU64::new(0));
        let mut subscribers = Vec::new();
        for (topic, is_static) in [(&cfg.tf, false), (&cfg.tf_static, true)] {
            let key = cfg.mapping.subscribe_key(topic, &ros2::types::TF_MESSAGE)?;
            let (buf, bad) = (tf.clone(), tf_malformed.clone());
            let sub = session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    if !take_tf(&buf, &s.payload().to_bytes(), is_static) {
                        bad.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
            subscribers.push(sub);
        }
        // A late joiner gets /tf_static from the robot's publication cache, as rmw_zenoh's
        // transient-local subscriptions do.
        if let Ok(key) = cfg.mapping.subscribe_key(&cfg.tf_static, &ros2::types::TF_MESSAGE) {
            if let Ok(replies) = session.get(format!("{key}/**")).timeout(Duration::from_secs(2)).await {
                while let Ok(r) = replies.recv_async().await {
                    if let Ok(s) = r.result() {
                        if !take_tf(&tf, &s.payload().to_bytes(), true) {
                            tf_malformed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
        }
        tracing::info!(action = %cfg.follow_path, speed_limit = %cfg.speed_limit, spray = %cfg.spray,
            base = %cfg.base_frame, "ROS 2 base");
        Ok(RosBase {
            cfg,
            action: Arc::new(action),
            speed,
            spray,
            tf,
            tf_malformed,
            _subscribers: subscribers,
            _node: node,
        })
    }

    /// The base in the map, (x, y, yaw), and its stamp in seconds; `None` without a chain
    /// or with a stale one.
    fn pose(&self) -> Option<(f64, [f64; 3])> {
        let tf = self.tf.lock().unwrap_or_else(|p| p.into_inner());
        let (stamp, m) = tf.latest(&self.cfg.map_frame, &self.cfg.base_frame).ok()?;
        let now = node::now_ns() as f64 / 1e9;
        let t = stamp.unwrap_or(now);
        if now - t > POSE_MAX_AGE_S {
            return None;
        }
        let yaw = m.rotation.euler_angles().2;
        Some((t, [m.translation.x, m.translation.y, yaw]))
    }

    fn path(&self, plan: &proto::CleaningPlan, from: usize) -> Path {
        let header = Header { stamp: Time::from_ns(node::now_ns()), frame_id: self.cfg.map_frame.clone() };
        let steps = &plan.steps[from.min(plan.steps.len())..];
        let mut yaw = 0.0;
        let poses = steps
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let (x, y) = (f64::from(s.pos_map_m[0]), f64::from(s.pos_map_m[1]));
                if let Some(n) = steps.get(k + 1) {
                    let (dx, dy) = (f64::from(n.pos_map_m[0]) - x, f64::from(n.pos_map_m[1]) - y);
                    if dx.abs() + dy.abs() > 1e-6 {
                        yaw = dy.atan2(dx);
                    }
                }
                PoseStamped {
                    header: header.clone(),
                    pose: Pose { position: Point { x, y, z: 0.0 }, orientation: Quaternion::from_yaw(yaw) },
                }
            })
            .collect();
        Path { header, poses }
    }

    async fn send_spray(&self, flows_l_per_s: &[f64]) {
        let n = flows_l_per_s.len() as u32;
        let msg = Float32MultiArray {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension { label: "section".into(), size: n, stride: n }],
                data_offset: 0,
            },
            data: flows_l_per_s.iter().map(|q| (q * 60.0) as f32).collect(),
        };
        if let Err(error) = self.spray.put(&msg, node::now_ns()).await {
            tracing::warn!(%error, "Spray command not sent");
        }
    }

    async fn send_limit(&self, mps: f64) {
        let msg = SpeedLimit {
            header: Header { stamp: Time::from_ns(node::now_ns()), frame_id: self.cfg.base_frame.clone() },
            percentage: false,
            speed_limit: mps,
        };
        if let Err(error) = self.speed.put(&msg, node::now_ns()).await {
            tracing::warn!(%error, "Speed limit not sent");
        }
    }
}

/// Puts the transforms of one `/tf` or `/tf_static` message into `buf`; false when the
/// message does not decode or holds a transform that is not one.
fn take_tf(buf: &Mutex<TfBuffer>, bytes: &[u8], is_static: bool) -> bool {
    let Ok(m) = ros2::decode::<TfMessage>(bytes) else { return false };
    let mut buf = buf.lock().unwrap_or_else(|p| p.into_inner());
    let mut ok = true;
    for t in &m.transforms {
        match (ros2::tf::rigid(t), t.header.stamp.to_ns()) {
            (Ok((parent, child, iso)), Some(ns)) => {
                buf.insert(&parent, &child, (!is_static).then_some(ns as f64 / 1e9), iso)
            }
            _ => ok = false,
        }
    }
    ok
}

/// A sprayed stretch is driven this much slower than its dwell allows: the flow follows
/// the measured pose a tick late, and a cell crossed in exactly its dwell at the top flow
/// would come out short.
const SPRAY_MARGIN: f64 = 0.7;

/// The speed a step needs: its pass speed, and slow enough to spend its dwell on its cell
/// with [`SPRAY_MARGIN`] to spare.
fn step_speed(s: &proto::PlanStep, res: f64) -> f64 {
    let pass = f64::from(s.speed_mps).max(0.01);
    if s.dwell_s > 0.0 {
        pass.min(SPRAY_MARGIN * res / f64::from(s.dwell_s))
    } else {
        pass
    }
}

/// A goal being followed.
struct Goal {
    id: Uuid,
    result: JoinHandle<Result<GetResultResponse<FollowPathResult>, CallError>>,
    meter: Meter,
    /// The last pose measured (stamp, pose), and where the commands sent then act.
    last: Option<(f64, [f64; 3])>,
    acting: Option<[f64; 3]>,
    /// Whether the last tick's pose was fresh, and the interval it closed, credited at
    /// the next tick if that one is fresh.
    was_fresh: bool,
    pending: Option<Interval>,
    last_tick: Instant,
    flows: Vec<f64>,
    speed: f64,
    limit: Option<(f64, Instant)>,
    /// When the status topic first said the goal ended.
    ended_at: Option<Instant>,
    /// How the goal ended, and when: a base standing at the end of its path still
    /// sprays the cell under it for up to [`FINISH`].
    ended: Option<(End, Instant)>,
}

/// How long a base that reached the end of its path stands spraying the cells still
/// short under its nozzle (Nav2 stops on the last pose, half over its cell).
const FINISH: Duration = Duration::from_secs(3);

/// The spray of one tick: where its commands acted (from, to), the flows, how long, and
/// whether the poses at both ends were fresh.
type Interval = ([f64; 3], [f64; 3], Vec<f64>, f64, bool);

/// How a goal ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum End {
    Succeeded,
    Aborted,
    Canceled,
    Lost,
}

impl End {
    fn of(status: i8) -> End {
        match status {
            GoalStatus::SUCCEEDED => End::Succeeded,
            GoalStatus::CANCELED => End::Canceled,
            _ => End::Aborted,
        }
    }

    fn counter(self) -> &'static str {
        match self {
            End::Succeeded => "goals_succeeded",
            End::Aborted => "goals_aborted",
            End::Canceled => "goals_canceled",
            End::Lost => "goals_lost",
        }
    }
}

impl Executor {
    /// Executes plans on the ROS 2 base until the puller is gone (see the module's text).
    pub async fn run_ros(
        &mut self,
        base: RosBase,
        mut offers: mpsc::Receiver<Offer>,
        idle: watch::Sender<Option<[f64; 2]>>,
    ) {
        let mut goal: Option<Goal> = None;
        let mut last_report = Instant::now();
        let mut malformed_seen = (0u64, 0u64);
        loop {
            let mut switched = false;
            while let Ok(o) = offers.try_recv() {
                switched |= self.consider(o);
            }
            if switched {
                if let Some(g) = goal.take() {
                    self.cancel(&base, g).await;
                }
            }
            if let Some((_, p)) = base.pose() {
                self.pos = [p[0], p[1]];
            }
            let bad = (base.tf_malformed.load(Ordering::Relaxed), base.action.malformed());
            if bad != malformed_seen {
                self.health.add("tf_malformed", bad.0 - malformed_seen.0);
                self.health.add("action_malformed", bad.1 - malformed_seen.1);
                malformed_seen = bad;
            }
            let waiting = self.run.is_none().then_some(self.pos);
            idle.send_if_modified(|v| std::mem::replace(v, waiting) != waiting);
            let Some(run) = self.run.as_ref() else {
                tokio::select! {
                    o = offers.recv() => match o {
                        Some(o) => { self.consider(o); }
                        None => return,
                    },
                    _ = tokio::time::sleep(Duration::from_millis(250)) => {}
                }
                continue;
            };
            let Some(g) = goal.as_mut() else {
                let from = run.next;
                let path = base.path(&run.plan, from);
                let want = FollowPathGoal {
                    path,
                    controller_id: base.cfg.controller_id.clone(),
                    goal_checker_id: base.cfg.goal_checker_id.clone(),
                    progress_checker_id: base.cfg.progress_checker_id.clone(),
                };
                match base.action.send_goal(&want, CALL).await {
                    Ok(id) => {
                        self.health.add("goals", 1);
                        tracing::info!(
                            plan = run.plan.plan_id,
                            poses = want.path.poses.len(),
                            "FollowPath goal accepted"
                        );
                        let action = base.action.clone();
                        let meter = Meter::new(
                            &run.plan,
                            from,
                            self.grid,
                            Nozzle::of_plan(&run.plan, self.spray_l_per_s),
                            self.spray_l_per_s,
                            |c| run.credited.contains(&c),
                        );
                        goal = Some(Goal {
                            id,
                            result: tokio::spawn(async move { action.result(id, RESULT).await }),
                            meter,
                            last: None,
                            acting: None,
                            was_fresh: false,
                            pending: None,
                            last_tick: Instant::now(),
                            flows: Vec::new(),
                            speed: 0.0,
                            limit: None,
                            ended_at: None,
                            ended: None,
                        });
                    }
                    Err(error) => {
                        tracing::warn!(%error, plan = run.plan.plan_id, "FollowPath goal not running; the plan's cells go back");
                        let reason = match &error {
                            GoalError::Rejected => "goals_rejected",
                            GoalError::Call(_) => "goals_unsent",
                        };
                        self.health.add(reason, 1);
                        self.end_run();
                        tokio::time::sleep(Duration::from_secs(1)).await;
                    }
                }
                continue;
            };
            tokio::time::sleep_until((g.last_tick + TICK).into()).await;
            if g.ended.is_none() {
                g.ended = self.tick(&base, g).await.map(|e| (e, Instant::now()));
            } else {
                self.tick(&base, g).await;
            }
            let end = match g.ended {
                Some((End::Succeeded, at)) if at.elapsed() < FINISH && g.flows.iter().any(|&q| q > 0.0) => None,
                e => e.map(|(e, _)| e),
            };
            if last_report.elapsed() >= Duration::from_secs(1) {
                self.emit();
                self.save();
                last_report = Instant::now();
            }
            if let Some(end) = end {
                let mut g = goal.take().expect("a goal is being followed");
                // The last interval, if the pose that closed it was fresh.
                if let (Some((a, b, flows, dt, true)), Some(run)) = (g.pending.take(), self.run.as_mut()) {
                    let before = g.meter.litres;
                    let done = g.meter.apply(a, b, &flows, dt);
                    run.credit(&done, g.meter.litres - before, 0.0);
                }
                base.send_spray(&vec![0.0; g.meter.sections()]).await;
                self.health.add(end.counter(), 1);
                tracing::info!(end = ?end, left = g.meter.left(), "FollowPath goal ended");
                self.end_run();
            }
        }
    }

    /// One tick of a goal: the dose of the interval just gone, the flows and speed limit
    /// for the next, progress along the plan; how the goal ended, if it did.
    async fn tick(&mut self, base: &RosBase, g: &mut Goal) -> Option<End> {
        let now = Instant::now();
        let dt = now.duration_since(g.last_tick).as_secs_f64();
        g.last_tick = now;
        let pose = base.pose();
        if pose.is_none() {
            // Ticks (20 a second) without a fresh pose: the spray is shut for them.
            self.health.add("pose_missing", 1);
        }
        let run = self.run.as_mut()?;
        let before = g.meter.litres;
        let mut done = Vec::new();
        // A pose is fresh when its stamp moved on since the last tick: the base is
        // reporting, so it is also taking the commands in time.
        let fresh = match (pose, g.last) {
            (Some((t, _)), Some((t0, _))) => t > t0,
            (Some(_), None) => true,
            (None, _) => false,
        };
        // Where the commands sent now act: the measured pose moved on by its age.
        let acting = pose.map(|(t, p)| {
            if let Some((t0, a)) = g.last {
                if t > t0 {
                    let v = (p[0] - a[0]).hypot(p[1] - a[1]) / (t - t0);
                    g.speed = 0.5 * g.speed + 0.5 * v;
                }
            }
            let age = node::now_ns() as f64 / 1e9 - t;
            ahead(p, g.speed, age + SPRAY_LATENCY_S)
        });
        // The last commands acted from where they were aimed to where these are. Their
        // dose is credited one tick later, once a fresh pose shows the base was taking
        // commands all along; an interval next to a stale pose (a base that stalled, and
        // took its commands late) is sprayed but credited to no cell.
        let interval = match (g.acting, acting) {
            (Some(a), Some(b)) => Some((a, b, std::mem::take(&mut g.flows), dt, g.was_fresh && fresh)),
            _ => None,
        };
        if let Some((a, b, flows, dt, ok)) = g.pending.take() {
            if ok && fresh {
                done = g.meter.apply(a, b, &flows, dt);
            } else {
                g.meter.spill(&flows, dt);
            }
        }
        g.pending = interval;
        g.was_fresh = fresh;
        run.credit(&done, g.meter.litres - before, dt);
        // The flows count the interval not yet credited as if it will be, so a cell
        // about done is not sprayed a tick too long.
        g.flows = match acting {
            Some(p) => match &g.pending {
                Some((a, b, f, dt, _)) => {
                    let mut m = g.meter.clone();
                    m.apply(*a, *b, f, *dt);
                    m.flows(p, g.speed)
                }
                None => g.meter.flows(p, g.speed),
            },
            None => vec![0.0; g.meter.sections()],
        };
        g.last = pose;
        g.acting = acting;
        tracing::trace!(?pose, ?acting, speed = g.speed, flows = ?g.flows, ?done, "tick");
        base.send_spray(&g.flows).await;
        if let Some((_, p)) = pose {
            run.advance([p[0], p[1]]);
            self.pos = [p[0], p[1]];
        }
        let res = run.plan.resolution_m;
        let limit = run.plan.steps[run.next.min(run.plan.steps.len())..]
            .iter()
            .take(LIMIT_AHEAD)
            .map(|s| step_speed(s, res))
            .fold(f64::INFINITY, f64::min);
        if limit.is_finite() {
            let stale = g.limit.is_none_or(|(l, at)| (l - limit).abs() > 0.02 * l || at.elapsed() >= LIMIT_EVERY);
            if stale {
                base.send_limit(limit).await;
                g.limit = Some((limit, Instant::now()));
            }
        }
        if g.ended.is_some() {
            return None;
        }
        if g.result.is_finished() {
            return Some(match (&mut g.result).await {
                Ok(Ok(r)) => {
                    if r.status != GoalStatus::SUCCEEDED {
                        tracing::warn!(status = r.status, code = r.result.error_code, msg = %r.result.error_msg, "FollowPath ended");
                    }
                    End::of(r.status)
                }
                Ok(Err(error)) => {
                    tracing::warn!(%error, "No FollowPath result");
                    End::Lost
                }
                Err(_) => End::Lost,
            });
        }
        match base.action.status(g.id) {
            Some(s) if GoalStatus::terminal(s) => {
                let at = *g.ended_at.get_or_insert(now);
                (at.elapsed() >= RESULT_GRACE).then(|| End::of(s))
            }
            _ => None,
        }
    }

    /// Cancels the goal of a plan that was replaced: its result is awaited a moment, and
    /// the spray shut.
    async fn cancel(&mut self, base: &RosBase, g: Goal) {
        match base.action.cancel(g.id, CALL).await {
            Ok(r) => tracing::info!(code = r.return_code, "FollowPath goal cancelled for a revised plan"),
            Err(error) => tracing::warn!(%error, "FollowPath cancel not answered"),
        }
        self.health.add("goals_canceled", 1);
        let mut result = g.result;
        if tokio::time::timeout(RESULT_GRACE, &mut result).await.is_err() {
            result.abort();
        }
        base.send_spray(&vec![0.0; g.meter.sections()]).await;
    }
}
