//! The attachment rmw_zenoh puts on every sample: sequence number (i64), source timestamp
//! in nanoseconds (i64), publisher GID (16 bytes), in Zenoh's own serialisation
//! (`zenoh_ext::ZSerializer`: little-endian integers, the GID with its length as a varint),
//! 33 bytes in all. Read where present, never required: a bridge sends none.

use zenoh_ext::{ZDeserializer, ZSerializer};

/// rmw's GID size.
pub const GID_LEN: usize = 16;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    pub sequence_number: i64,
    pub source_timestamp_ns: i64,
    pub gid: [u8; GID_LEN],
}

impl Attachment {
    pub fn to_bytes(&self) -> zenoh::bytes::ZBytes {
        let mut s = ZSerializer::new();
        s.serialize(self.sequence_number);
        s.serialize(self.source_timestamp_ns);
        s.serialize(self.gid);
        s.finish()
    }

    /// `None` for an attachment that is not rmw_zenoh's.
    pub fn from_bytes(bytes: &zenoh::bytes::ZBytes) -> Option<Attachment> {
        let mut d = ZDeserializer::new(bytes);
        let sequence_number = d.deserialize::<i64>().ok()?;
        let source_timestamp_ns = d.deserialize::<i64>().ok()?;
        let gid = d.deserialize::<[u8; GID_LEN]>().ok()?;
        d.done().then_some(Attachment { sequence_number, source_timestamp_ns, gid })
    }
}

/// The GID of entity `entity` of `session`: the session's id, the entity's below it.
pub fn gid(session: &zenoh::Session, entity: u64) -> [u8; GID_LEN] {
    let mut gid = [0u8; GID_LEN];
    let zid = session.zid().to_le_bytes();
    gid[..8].copy_from_slice(&zid[..8]);
    gid[8..].copy_from_slice(&entity.to_le_bytes());
    gid
}

/// The wall clock in ns, as a source timestamp.
pub fn now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos().min(i64::MAX as u128) as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layout_is_seq_stamp_then_the_gid_with_its_length() {
        let a = Attachment { sequence_number: 7, source_timestamp_ns: 9, gid: [0xab; GID_LEN] };
        let b = a.to_bytes().to_bytes().to_vec();
        let mut want = vec![7, 0, 0, 0, 0, 0, 0, 0, 9, 0, 0, 0, 0, 0, 0, 0, 16];
        want.extend([0xab; GID_LEN]);
        assert_eq!(b, want);
        assert_eq!(Attachment::from_bytes(&a.to_bytes()), Some(a));
        assert_eq!(Attachment::from_bytes(&zenoh::bytes::ZBytes::from(vec![1u8, 2, 3])), None);
    }
}
