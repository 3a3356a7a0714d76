//! The one strict `encode`/`decode` pair for every message, in postcard or JSON.

use serde::{de::DeserializeOwned, Serialize};

use crate::Validate;

/// Which of the two encodings a payload uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Format {
    #[default]
    Postcard,
    Json,
}

impl Format {
    /// MIME type written into a Zenoh sample's encoding.
    pub const POSTCARD_MIME: &'static str = "application/x-postcard";
    pub const JSON_MIME: &'static str = "application/json";

    /// `application/json` (with or without a schema suffix) and `text/json` mean JSON;
    /// anything else is postcard, the default.
    pub fn from_mime(mime: &str) -> Format {
        let base = mime.split(';').next().unwrap_or("").trim();
        if base.eq_ignore_ascii_case(Self::JSON_MIME) || base.eq_ignore_ascii_case("text/json") {
            Format::Json
        } else {
            Format::Postcard
        }
    }

    /// The `format=` selector parameter: `json` asks for JSON, anything else or nothing
    /// gives postcard.
    pub fn from_param(param: Option<&str>) -> Format {
        match param {
            Some(p) if p.eq_ignore_ascii_case("json") => Format::Json,
            _ => Format::Postcard,
        }
    }

    pub fn mime(self) -> &'static str {
        match self {
            Format::Postcard => Self::POSTCARD_MIME,
            Format::Json => Self::JSON_MIME,
        }
    }
}

/// Bounds a decoded message must respect.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Positions beyond this many metres from the map origin are outside any map.
    pub max_abs_pos_m: f32,
    /// Most people one frame may carry.
    pub max_people: usize,
    /// Most cells one grid or plan may carry.
    pub max_cells: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_abs_pos_m: 10_000.0, max_people: 512, max_cells: 4_000_000 }
    }
}

/// Why a payload was refused. `reason()` is the stable counter name used in health.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DecodeError {
    #[error("malformed postcard: {0}")]
    Postcard(String),
    #[error("malformed JSON: {0}")]
    Json(String),
    #[error("{0} trailing bytes after the message")]
    TrailingBytes(usize),
    #[error("unsupported schema version {0}")]
    Version(u16),
    #[error("field `{0}` is not a finite number")]
    NonFinite(&'static str),
    #[error("field `{field}` is out of range: {value}")]
    OutOfRange { field: &'static str, value: f64 },
    #[error("field `{field}` has {len} items, more than the bound {max}")]
    TooMany { field: &'static str, len: usize, max: usize },
    #[error("field `{0}` is not a valid id")]
    BadId(&'static str),
    #[error("field `{0}` is inconsistent: {1}")]
    Inconsistent(&'static str, String),
}

impl DecodeError {
    /// A short, stable name for health counters.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::Postcard(_) => "malformed_postcard",
            DecodeError::Json(_) => "malformed_json",
            DecodeError::TrailingBytes(_) => "trailing_bytes",
            DecodeError::Version(_) => "bad_version",
            DecodeError::NonFinite(_) => "non_finite",
            DecodeError::OutOfRange { .. } => "out_of_range",
            DecodeError::TooMany { .. } => "too_many",
            DecodeError::BadId(_) => "bad_id",
            DecodeError::Inconsistent(..) => "inconsistent",
        }
    }
}

/// Encodes a message. Encoding a well-formed in-memory value cannot fail for either
/// format (no maps with non-string keys, no non-finite JSON numbers are produced by
/// validated values), so this returns bytes directly; a failure is a programming error
/// reported as an empty payload that every decoder refuses.
pub fn encode<T: Serialize>(msg: &T, format: Format) -> Vec<u8> {
    let bytes = match format {
        Format::Postcard => postcard::to_stdvec(msg).ok(),
        Format::Json => serde_json::to_vec(msg).ok(),
    };
    bytes.unwrap_or_default()
}

/// Decodes and validates with the default `Limits`.
pub fn decode<T: DeserializeOwned + Validate>(bytes: &[u8], format: Format) -> Result<T, DecodeError> {
    decode_with(bytes, format, &Limits::default())
}

/// Decodes strictly: no trailing bytes, the right version, finite in-range numbers.
pub fn decode_with<T: DeserializeOwned + Validate>(
    bytes: &[u8],
    format: Format,
    limits: &Limits,
) -> Result<T, DecodeError> {
    let msg: T = match format {
        Format::Postcard => {
            let (msg, rest) =
                postcard::take_from_bytes::<T>(bytes).map_err(|e| DecodeError::Postcard(e.to_string()))?;
            if !rest.is_empty() {
                return Err(DecodeError::TrailingBytes(rest.len()));
            }
            msg
        }
        Format::Json => serde_json::from_slice::<T>(bytes).map_err(|e| DecodeError::Json(e.to_string()))?,
    };
    msg.validate(limits)?;
    Ok(msg)
}
