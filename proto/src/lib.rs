//! The Proxemap wire: message types, their strict postcard/JSON codec, and key expressions.
//!
//! This is the only crate whose types cross a process boundary. Process crates convert
//! these types into their own internal ones at the edge.

pub mod codec;
pub mod keys;
pub mod msg;
pub mod validate;

pub use codec::{decode, decode_with, encode, DecodeError, Format, Limits};
pub use msg::*;
pub use validate::{valid_id, Validate};

/// The schema version every message carries in its `version` field.
pub const VERSION: u16 = 1;
