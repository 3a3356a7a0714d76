//! A ROS 2 action client on Zenoh. An action is three services and two topics under
//! `<action>/_action/` (ROS 2's design, "Actions"; rmw_zenoh maps each like any other
//! service or topic): `send_goal` (the goal and the id the client chose, accepted or not),
//! `get_result` (answered when the goal ends), `cancel_goal` (`action_msgs/srv/CancelGoal`),
//! and the `feedback` (`<Action>_FeedbackMessage`) and `status`
//! (`action_msgs/msg/GoalStatusArray`) topics. Feedback and status are kept per goal as
//! they arrive; a sample that does not decode is counted, never fatal.

use std::collections::HashMap;
use std::marker::PhantomData;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;

use crate::msg::{
    CancelGoalRequest, CancelGoalResponse, FeedbackMessage, FollowPathFeedback, FollowPathGoal, FollowPathResult,
    GetResultRequest, GetResultResponse, GoalInfo, GoalStatusArray, SendGoalRequest, SendGoalResponse, Time, Uuid,
};
use crate::service::{CallError, Client};
use crate::{types, Mapping, Node, Qos, RosType};

/// An action type: its goal, result and feedback, and the types its parts are keyed by.
pub trait Action: Send + Sync + 'static {
    type Goal: Serialize + Send + Sync;
    type Result: DeserializeOwned + Send;
    type Feedback: DeserializeOwned + Clone + Send + 'static;
    const SEND_GOAL: RosType;
    const GET_RESULT: RosType;
    const FEEDBACK_MESSAGE: RosType;
}

/// `nav2_msgs/action/FollowPath`: Nav2's controller server follows a path.
pub struct FollowPath;

impl Action for FollowPath {
    type Goal = FollowPathGoal;
    type Result = FollowPathResult;
    type Feedback = FollowPathFeedback;
    const SEND_GOAL: RosType = types::srv::FOLLOW_PATH_SEND_GOAL;
    const GET_RESULT: RosType = types::srv::FOLLOW_PATH_GET_RESULT;
    const FEEDBACK_MESSAGE: RosType = types::FOLLOW_PATH_FEEDBACK_MESSAGE;
}

/// Why a goal is not running.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GoalError {
    #[error("the action server rejected the goal")]
    Rejected,
    #[error(transparent)]
    Call(#[from] CallError),
}

impl GoalError {
    pub fn reason(&self) -> &'static str {
        match self {
            GoalError::Rejected => "goal_rejected",
            GoalError::Call(e) => e.reason(),
        }
    }
}

struct Seen<F> {
    status: HashMap<Uuid, i8>,
    feedback: HashMap<Uuid, F>,
}

/// The most goals whose status and feedback are kept (a peer inventing ids must not grow
/// the maps without bound): past it, they are forgotten and start again.
const MAX_GOALS: usize = 256;

pub struct ActionClient<A: Action> {
    name: String,
    send_goal: Client,
    get_result: Client,
    cancel: Client,
    seen: Arc<Mutex<Seen<A::Feedback>>>,
    malformed: Arc<AtomicU64>,
    _subscribers: [Subscriber<()>; 2],
    _tokens: Vec<LivelinessToken>,
    _action: PhantomData<A>,
}

fn part(action: &str, what: &str) -> String {
    format!("{}/_action/{what}", action.trim_end_matches('/'))
}

fn kept<T>(m: &mut HashMap<Uuid, T>, id: Uuid, v: T) {
    if m.len() >= MAX_GOALS && !m.contains_key(&id) {
        m.clear();
    }
    m.insert(id, v);
}

impl<A: Action> ActionClient<A> {
    /// A client of the action `action` (a ROS 2 name, `/follow_path`).
    pub async fn declare(
        session: &zenoh::Session,
        mapping: &Mapping,
        node: Option<&Node>,
        action: &str,
    ) -> anyhow::Result<ActionClient<A>> {
        let send_goal = Client::declare(session, mapping, node, &part(action, "send_goal"), A::SEND_GOAL).await?;
        let get_result = Client::declare(session, mapping, node, &part(action, "get_result"), A::GET_RESULT).await?;
        let cancel =
            Client::declare(session, mapping, node, &part(action, "cancel_goal"), types::srv::CANCEL_GOAL).await?;
        let seen = Arc::new(Mutex::new(Seen { status: HashMap::new(), feedback: HashMap::new() }));
        let malformed = Arc::new(AtomicU64::new(0));
        let (feedback_topic, status_topic) = (part(action, "feedback"), part(action, "status"));
        let (s, bad) = (seen.clone(), malformed.clone());
        let feedback = session
            .declare_subscriber(mapping.subscribe_key(&feedback_topic, &A::FEEDBACK_MESSAGE)?)
            .callback(move |sample| match crate::decode::<FeedbackMessage<A::Feedback>>(&sample.payload().to_bytes()) {
                Ok(m) => kept(&mut s.lock().unwrap_or_else(|p| p.into_inner()).feedback, m.goal_id, m.feedback),
                Err(_) => {
                    bad.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {feedback_topic}: {e}"))?;
        let (s, bad) = (seen.clone(), malformed.clone());
        let status = session
            .declare_subscriber(mapping.subscribe_key(&status_topic, &types::GOAL_STATUS_ARRAY)?)
            .callback(move |sample| match crate::decode::<GoalStatusArray>(&sample.payload().to_bytes()) {
                Ok(m) => {
                    let mut s = s.lock().unwrap_or_else(|p| p.into_inner());
                    for g in m.status_list {
                        kept(&mut s.status, g.goal_info.goal_id, g.status);
                    }
                }
                Err(_) => {
                    bad.fetch_add(1, Ordering::Relaxed);
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to {status_topic}: {e}"))?;
        let mut tokens = Vec::new();
        if let Some(n) = node {
            for (topic, ty) in [(&feedback_topic, A::FEEDBACK_MESSAGE), (&status_topic, types::GOAL_STATUS_ARRAY)] {
                let (_, token) = n.declare_endpoint(session, "MS", topic, &ty, &Qos::STREAM.token()).await?;
                tokens.push(token);
            }
        }
        Ok(ActionClient {
            name: action.to_string(),
            send_goal,
            get_result,
            cancel,
            seen,
            malformed,
            _subscribers: [feedback, status],
            _tokens: tokens,
            _action: PhantomData,
        })
    }

    /// Sends `goal` under a fresh random id; the id once the server accepted it.
    pub async fn send_goal(&self, goal: &A::Goal, timeout: Duration) -> Result<Uuid, GoalError> {
        let goal_id = Uuid { uuid: rand::random() };
        let r: SendGoalResponse = self.send_goal.call(&SendGoalRequest { goal_id, goal }, timeout).await?;
        if r.accepted {
            Ok(goal_id)
        } else {
            Err(GoalError::Rejected)
        }
    }

    /// The goal's end status and result: the server answers once the goal has ended.
    pub async fn result(&self, goal_id: Uuid, timeout: Duration) -> Result<GetResultResponse<A::Result>, CallError> {
        self.get_result.call(&GetResultRequest { goal_id }, timeout).await
    }

    /// Asks the server to cancel the goal.
    pub async fn cancel(&self, goal_id: Uuid, timeout: Duration) -> Result<CancelGoalResponse, CallError> {
        let req = CancelGoalRequest { goal_info: GoalInfo { goal_id, stamp: Time::default() } };
        self.cancel.call(&req, timeout).await
    }

    /// The goal's last status on the status topic.
    pub fn status(&self, goal_id: Uuid) -> Option<i8> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner()).status.get(&goal_id).copied()
    }

    /// The goal's last feedback.
    pub fn feedback(&self, goal_id: Uuid) -> Option<A::Feedback> {
        self.seen.lock().unwrap_or_else(|p| p.into_inner()).feedback.get(&goal_id).cloned()
    }

    /// Feedback and status samples that did not decode.
    pub fn malformed(&self) -> u64 {
        self.malformed.load(Ordering::Relaxed)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
}
