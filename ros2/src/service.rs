//! A ROS 2 service client on Zenoh, as rmw_zenoh calls a service: a get on the service's
//! key (`<domain>/<service>/<DDS service type>/<service hash>`), no consolidation, the request's CDR as payload and the attachment every rmw_zenoh sample
//! carries (sequence number, source time, the client's GID). The server replies with the
//! response's CDR and an attachment of the same sequence number and GID. Read in
//! rmw_zenoh's `docs/design.md` ("Services") and PyPI `zenoh-ros2-sdk` 0.1.8
//! (`service_client.py`, `service_server.py`).
//!
//! The client asks with `*` for the hash, so a server hashing the type for another
//! distribution still answers; its graph token (`SC`) carries the exact hash. That is why
//! it targets every matching queryable, not rmw_zenoh's all-complete: a complete
//! queryable is only asked by queries its own key covers, and `.../<hash>` does not
//! cover `.../*`.

use std::sync::atomic::{AtomicI64, Ordering};
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::Serialize;
use zenoh::bytes::Encoding;
use zenoh::liveliness::LivelinessToken;
use zenoh::query::{ConsolidationMode, QueryTarget};

use crate::attachment::{Attachment, GID_LEN};
use crate::{CdrError, Mapping, Node, RosType};

/// Why a call gave no response.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CallError {
    #[error("no server of {0} answered")]
    NoServer(String),
    #[error("the server of {service} replied with an error: {error}")]
    Replied { service: String, error: String },
    #[error("the response of {service} does not decode: {error}")]
    Decode { service: String, error: CdrError },
    #[error("calling {service}: {error}")]
    Zenoh { service: String, error: String },
}

impl CallError {
    /// A short name for counting by reason.
    pub fn reason(&self) -> &'static str {
        match self {
            CallError::NoServer(_) => "no_server",
            CallError::Replied { .. } => "error_reply",
            CallError::Decode { error, .. } => error.reason(),
            CallError::Zenoh { .. } => "zenoh",
        }
    }
}

pub struct Client {
    session: zenoh::Session,
    service: String,
    key: String,
    gid: [u8; GID_LEN],
    seq: AtomicI64,
    _token: Option<LivelinessToken>,
}

impl Client {
    /// A client of `service` (type `ty`) under `mapping`; with a `node`, its graph token.
    pub async fn declare(
        session: &zenoh::Session,
        mapping: &Mapping,
        node: Option<&Node>,
        service: &str,
        ty: RosType,
    ) -> anyhow::Result<Client> {
        let key = mapping.subscribe_key(service, &ty)?;
        let (entity, token) = match node {
            Some(n) => {
                let (entity, token) =
                    n.declare_endpoint(session, "SC", service, &ty, &crate::Qos::STREAM.token()).await?;
                (entity, Some(token))
            }
            None => (0, None),
        };
        Ok(Client {
            session: session.clone(),
            service: service.to_string(),
            key,
            gid: crate::attachment::gid(session, entity),
            seq: AtomicI64::new(0),
            _token: token,
        })
    }

    /// Calls the service with `req`; the first response that decodes, within `timeout`.
    pub async fn call<Req: Serialize, Resp: DeserializeOwned>(
        &self,
        req: &Req,
        timeout: Duration,
    ) -> Result<Resp, CallError> {
        let seq = self.seq.fetch_add(1, Ordering::Relaxed) + 1;
        let a = Attachment { sequence_number: seq, source_timestamp_ns: crate::attachment::now_ns(), gid: self.gid };
        let zenoh_error = |e: zenoh::Error| CallError::Zenoh { service: self.service.clone(), error: e.to_string() };
        let replies = self
            .session
            .get(&self.key)
            .payload(crate::encode(req))
            .encoding(Encoding::APPLICATION_CDR)
            .attachment(a.to_bytes())
            .target(QueryTarget::All)
            .consolidation(ConsolidationMode::None)
            .timeout(timeout)
            .await
            .map_err(zenoh_error)?;
        let mut last = CallError::NoServer(self.service.clone());
        while let Ok(reply) = replies.recv_async().await {
            match reply.result() {
                Ok(sample) => {
                    // A reply to another call of ours (a server answering late) is not this one's.
                    let mine = sample
                        .attachment()
                        .and_then(Attachment::from_bytes)
                        .is_none_or(|r| r.sequence_number == seq && r.gid == self.gid);
                    if !mine {
                        continue;
                    }
                    match crate::decode::<Resp>(&sample.payload().to_bytes()) {
                        Ok(resp) => return Ok(resp),
                        Err(error) => last = CallError::Decode { service: self.service.clone(), error },
                    }
                }
                Err(e) => {
                    let error = e.payload().try_to_string().map(|s| s.into_owned()).unwrap_or_default();
                    last = CallError::Replied { service: self.service.clone(), error };
                }
            }
        }
        Err(last)
    }

    pub fn key(&self) -> &str {
        &self.key
    }
}
