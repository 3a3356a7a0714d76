//! CDR with its 4-byte encapsulation header, as ROS 2 puts it on the wire: `00 01 00 00`
//! little endian (what ROS 2 writes), `00 00 00 00` big endian (read too).

use byteorder::{BigEndian, LittleEndian};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// A payload that is not a message of the type asked for.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    #[error("CDR payload of {0} bytes has no encapsulation header")]
    Short(usize),
    #[error("CDR encapsulation {0:#06x} is not plain CDR (little or big endian)")]
    Encapsulation(u16),
    #[error("CDR payload of {0} bytes is over the {1}-byte limit")]
    TooLarge(usize, usize),
    #[error("CDR body does not decode: {0}")]
    Body(String),
}

impl CdrError {
    /// A short name for counting by reason.
    pub fn reason(&self) -> &'static str {
        match self {
            CdrError::Short(_) => "cdr_short",
            CdrError::Encapsulation(_) => "cdr_encapsulation",
            CdrError::TooLarge(..) => "cdr_too_large",
            CdrError::Body(_) => "cdr_malformed",
        }
    }
}

/// The largest payload decoded (a 4K RGB image is 25 MB).
pub const MAX_PAYLOAD: usize = 64 << 20;

const CDR_BE: u16 = 0x0000;
const CDR_LE: u16 = 0x0001;

/// `msg` as little-endian CDR with its encapsulation header.
pub fn encode<T: Serialize>(msg: &T) -> Vec<u8> {
    let mut out = vec![0x00, 0x01, 0x00, 0x00];
    // Serialising into memory fails only for types serde's CDR cannot express (maps,
    // untagged enums), none of which are ROS messages.
    let body = cdr_encoding::to_vec::<T, LittleEndian>(msg).expect("a ROS message serialises to CDR");
    out.extend_from_slice(&body);
    out
}

/// A message of type `T` from CDR with its encapsulation header, either endianness.
/// Trailing bytes (alignment padding some writers leave) are allowed.
pub fn decode<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, CdrError> {
    if bytes.len() > MAX_PAYLOAD {
        return Err(CdrError::TooLarge(bytes.len(), MAX_PAYLOAD));
    }
    let (head, body) = bytes.split_at_checked(4).ok_or(CdrError::Short(bytes.len()))?;
    let kind = u16::from_be_bytes([head[0], head[1]]);
    let decoded = match kind {
        CDR_LE => cdr_encoding::from_bytes::<T, LittleEndian>(body),
        CDR_BE => cdr_encoding::from_bytes::<T, BigEndian>(body),
        other => return Err(CdrError::Encapsulation(other)),
    };
    decoded.map(|(msg, _)| msg).map_err(|e| CdrError::Body(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::{Header, OccupancyGrid, Time};

    #[test]
    fn a_header_is_laid_out_as_cdr() {
        let h = Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "map".into() };
        let b = encode(&h);
        // Header, sec, nanosec, then the string: its length with the NUL, bytes, NUL.
        assert_eq!(b, [0, 1, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 4, 0, 0, 0, b'm', b'a', b'p', 0]);
        assert_eq!(decode::<Header>(&b), Ok(h));
    }

    #[test]
    fn big_endian_is_read_and_bad_headers_are_refused() {
        let be = [0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0, 1, 0];
        assert_eq!(decode::<Header>(&be), Ok(Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: String::new() }));
        assert_eq!(decode::<Header>(&[0, 1]), Err(CdrError::Short(2)));
        assert_eq!(decode::<Header>(&[0, 7, 0, 0, 1]), Err(CdrError::Encapsulation(7)));
        assert!(matches!(decode::<Header>(&[0, 1, 0, 0, 1, 0]), Err(CdrError::Body(_))));
    }

    #[test]
    fn a_length_beyond_the_payload_is_refused_not_allocated() {
        let mut b = encode(&OccupancyGrid::default());
        let n = b.len();
        // The data sequence's length is the last four bytes: claim 2^31 cells.
        b[n - 4..].copy_from_slice(&0x8000_0000u32.to_le_bytes());
        assert!(matches!(decode::<OccupancyGrid>(&b), Err(CdrError::Body(_))));
    }
}
