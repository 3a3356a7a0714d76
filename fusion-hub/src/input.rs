//! The hub's inputs as bytes: one detection or progress payload applied to the state
//! (and, for a replay, the plans the live hub handed out).
//! The live hub (`serve.rs`) and `replay` both go through these functions, so a replay
//! runs exactly the code the live hub ran.

use proto::{keys, CleaningPlan, DetectionFrame, Format, Limits, Progress, Source};

use crate::plan::Planner;
use crate::state::HubState;
use crate::ClockMode;

/// Why an input changed nothing; `reason()` names the health counter it counts under.
#[derive(Debug, thiserror::Error)]
pub enum Refused {
    #[error("bad key {0}")]
    BadKey(String),
    #[error(transparent)]
    Decode(#[from] proto::DecodeError),
    #[error(transparent)]
    Frame(#[from] crate::state::Reject),
    #[error("progress of {cleaner:?} on key {key}")]
    ProgressKey { cleaner: String, key: String },
    #[error(transparent)]
    Progress(#[from] crate::plan::ProgressRefused),
    /// A replay's record of its own that does not parse (`reason` names which).
    #[error("{why}")]
    Record { why: String, reason: &'static str },
}

impl Refused {
    pub fn reason(&self) -> &'static str {
        match self {
            Refused::BadKey(_) => "bad_key",
            Refused::Decode(e) => e.reason(),
            Refused::Frame(e) => e.reason(),
            Refused::ProgressKey { .. } => "source_mismatch",
            Refused::Progress(e) => e.reason(),
            Refused::Record { reason, .. } => reason,
        }
    }
}

/// One detection payload as it arrived: on `key`, at `arrival_ns` (hub time), from the
/// Zenoh publisher `publisher` where the sample said.
#[derive(Debug, Clone, Copy)]
pub struct Arrived<'a> {
    pub key: &'a str,
    pub payload: &'a [u8],
    pub format: Format,
    pub arrival_ns: u64,
    pub publisher: Option<&'a str>,
}

/// Decodes, validates and ingests one detection payload. On the wall clock the arrival
/// also moves the hub clock first.
pub fn detection(state: &mut HubState, a: Arrived<'_>, clock: ClockMode, limits: &Limits) -> Result<u64, Refused> {
    let Arrived { key, payload, format, arrival_ns, publisher } = a;
    let (kind, id) = keys::parse_detections(&state.site_id, key).ok_or_else(|| Refused::BadKey(key.to_string()))?;
    let frame: DetectionFrame = proto::decode_with(payload, format, limits)?;
    if clock == ClockMode::Wall {
        state.tick(arrival_ns);
    }
    state.ingest_from(&frame, &Source { kind, id }, arrival_ns, publisher)?;
    Ok(frame.stamp_ns)
}

/// Decodes one cleaner progress payload from `key` and applies it: the cells its sender
/// may report lose their soiling (`Planner::progress` says which, and what is refused).
pub fn progress(
    state: &mut HubState,
    planner: &mut Planner,
    key: &str,
    payload: &[u8],
    format: Format,
    limits: &Limits,
) -> Result<(), Refused> {
    let p: Progress = proto::decode_with(payload, format, limits)?;
    if keys::parse_progress(&state.site_id, key).as_deref() != Some(p.cleaner.as_str()) {
        return Err(Refused::ProgressKey { cleaner: p.cleaner, key: key.to_string() });
    }
    if !planner.progress(state, &p)? {
        tracing::debug!(%key, seq = p.seq, "Duplicate progress ignored");
    }
    Ok(())
}

/// A plan the live hub handed out, as recorded: a replay's planner holds it as the live
/// one did, so later progress is checked against the same leases.
pub fn plan(
    state: &HubState,
    planner: &mut Planner,
    payload: &[u8],
    format: Format,
    limits: &Limits,
) -> Result<(), Refused> {
    let p: CleaningPlan = proto::decode_with(payload, format, limits)?;
    planner.adopt(state, p);
    Ok(())
}
