//! Glue between `proto`'s codec and Zenoh samples, queries and replies.

use proto::{DecodeError, Format, Limits, Validate};
use serde::{de::DeserializeOwned, Serialize};
use zenoh::bytes::Encoding;

/// The wire format a sample or query payload's encoding names.
pub fn format_of(encoding: &Encoding) -> Format {
    Format::from_mime(&encoding.to_string())
}

/// Decodes a payload in the format its encoding names.
pub fn decode_bytes<T: DeserializeOwned + Validate>(
    payload: &zenoh::bytes::ZBytes,
    encoding: &Encoding,
    limits: &Limits,
) -> Result<T, DecodeError> {
    let bytes = payload.to_bytes();
    proto::decode_with(&bytes, format_of(encoding), limits)
}

/// The format a query asks for with `?format=json`; postcard otherwise.
pub fn query_format(query: &zenoh::query::Query) -> Format {
    Format::from_param(query.parameters().get("format"))
}

/// Publishes `msg` on `key` in `format`, with the matching Zenoh encoding.
pub async fn publish<T: Serialize>(
    session: &zenoh::Session,
    key: &str,
    msg: &T,
    format: Format,
) -> Result<(), zenoh::Error> {
    session.put(key, proto::encode(msg, format)).encoding(Encoding::from(format.mime())).await
}

/// Replies to `query` with `msg` on `key`, in the format the query asked for. A reply
/// that cannot be sent (the querier left) is logged, not returned: nothing can be done.
pub async fn reply<T: Serialize>(query: &zenoh::query::Query, key: &str, msg: &T) {
    let format = query_format(query);
    if let Err(error) = query.reply(key, proto::encode(msg, format)).encoding(Encoding::from(format.mime())).await {
        tracing::debug!(%key, %error, "Reply not sent");
    }
}

/// Declares a postcard publisher on `key` with the congestion control the key needs:
/// `Block` for what must not be lost (detections, progress), `Drop` for state streams
/// where only the latest matters (poses).
pub async fn publisher(
    session: &zenoh::Session,
    key: &str,
    congestion: zenoh::qos::CongestionControl,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    publisher_at(session, key, congestion, zenoh::qos::Priority::DEFAULT).await
}

/// `publisher` at Zenoh priority `priority` (each priority is queued apart on every link).
pub async fn publisher_at(
    session: &zenoh::Session,
    key: &str,
    congestion: zenoh::qos::CongestionControl,
    priority: zenoh::qos::Priority,
) -> anyhow::Result<zenoh::pubsub::Publisher<'static>> {
    session
        .declare_publisher(key.to_string())
        .encoding(Encoding::from(Format::POSTCARD_MIME))
        .congestion_control(congestion)
        .priority(priority)
        .await
        .map_err(|e| anyhow::anyhow!("declaring publisher {key}: {e}"))
}
