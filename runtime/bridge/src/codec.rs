//! The bytes of the invs-msgs types that cross hosts: each header as it is in shared memory
//! (the layout of docs/messages.md, which the layout hash in the header pins; the map header
//! without the unused tail of its per-vehicle transit array) and only the valid elements of a
//! list (`count` × 40 bytes of a 10 KB object list), so an empty list
//! costs its header. Decoding checks every length and count; a bad one is a malformed
//! message, never a panic.

use invs_msgs::{
    FrameHeader, FrameTick, GLOBAL_MAP_CAPACITY, MapHeader, MapObject, ModelHeader,
    OBJECT_LIST_CAPACITY, ObjectMsg, UploadAck, UploadHeader,
};

/// A `#[repr(C)]` message type without padding whose every bit pattern is valid (integers
/// and floats only), so it can be viewed as bytes and read back from any bytes.
///
/// # Safety
/// The type must have no padding bytes and no field with invalid bit patterns.
pub unsafe trait Wire: Copy + Default {}

// The sizes pin "no padding": each equals the sum of its fields (docs/messages.md).
const _: () = assert!(core::mem::size_of::<FrameHeader>() == 112);
const _: () = assert!(core::mem::size_of::<MapHeader>() == 8408);
const _: () = assert!(core::mem::size_of::<FrameTick>() == 16);
const _: () = assert!(core::mem::size_of::<ObjectMsg>() == 40);
const _: () = assert!(core::mem::size_of::<MapObject>() == 48);
const _: () = assert!(core::mem::size_of::<ModelHeader>() == 56);
const _: () = assert!(core::mem::size_of::<UploadHeader>() == 64);
const _: () = assert!(core::mem::size_of::<UploadAck>() == 16);

// SAFETY: repr(C) structs of u64/u32/f64/f32 (and arrays of them) whose sizes, asserted
// above, equal the sum of their fields: no padding, every bit pattern valid.
unsafe impl Wire for FrameHeader {}
// SAFETY: as above.
unsafe impl Wire for MapHeader {}
// SAFETY: as above.
unsafe impl Wire for FrameTick {}
// SAFETY: as above.
unsafe impl Wire for ObjectMsg {}
// SAFETY: as above.
unsafe impl Wire for MapObject {}
// SAFETY: as above.
unsafe impl Wire for ModelHeader {}
// SAFETY: as above.
unsafe impl Wire for UploadHeader {}
// SAFETY: as above.
unsafe impl Wire for UploadAck {}

/// The bytes of `items`.
pub fn bytes_of<T: Wire>(items: &[T]) -> &[u8] {
    // SAFETY: `T: Wire` has no padding, so every byte of the slice is initialised; the
    // length is the slice's size in bytes and u8 has alignment 1.
    unsafe {
        core::slice::from_raw_parts(items.as_ptr().cast::<u8>(), core::mem::size_of_val(items))
    }
}

/// Reads one `T` from exactly `size_of::<T>()` bytes.
pub fn read<T: Wire>(b: &[u8]) -> Option<T> {
    if b.len() != core::mem::size_of::<T>() {
        return None;
    }
    // SAFETY: the length was checked; `T: Wire` makes any bytes a valid `T`;
    // `read_unaligned` has no alignment requirement.
    Some(unsafe { core::ptr::read_unaligned(b.as_ptr().cast::<T>()) })
}

/// Copies `b` (a whole number of `T`s, at most `cap`) into `out`; the element count.
pub fn read_slice<T: Wire>(b: &[u8], out: &mut [T], cap: usize) -> Option<usize> {
    let sz = core::mem::size_of::<T>();
    if !b.len().is_multiple_of(sz) || b.len() / sz > cap.min(out.len()) {
        return None;
    }
    let n = b.len() / sz;
    for (i, o) in out[..n].iter_mut().enumerate() {
        *o = read(&b[i * sz..(i + 1) * sz])?;
    }
    Some(n)
}

/// An object list's elements from the wire: `header.count` must match the bytes.
pub fn read_objects(h: &FrameHeader, b: &[u8], out: &mut [ObjectMsg]) -> Option<usize> {
    let n = read_slice(b, out, OBJECT_LIST_CAPACITY)?;
    (n == h.count as usize).then_some(n)
}

/// Bytes of a map header up to its `list_transit_ns` (the part every map carries in full).
const MAP_HEADER_FIXED: usize = core::mem::offset_of!(MapHeader, list_transit_ns);

/// A map header's bytes on the wire: the fixed part and the transit times of its
/// `expected_lists` vehicles only (the rest are 0 by the header's rule), so a map of a
/// 5-vehicle fleet costs 256 header bytes, not the 8 KiB of the 1024-vehicle array.
pub fn map_header_bytes(h: &MapHeader) -> &[u8] {
    let k = (h.expected_lists as usize).min(h.list_transit_ns.len());
    &bytes_of(core::slice::from_ref(h))[..MAP_HEADER_FIXED + 8 * k]
}

/// A map header from [`map_header_bytes`]: the fixed part plus `expected_lists` transit times,
/// exactly; the rest of the array 0.
pub fn read_map_header(b: &[u8]) -> Option<MapHeader> {
    let mut h = MapHeader::default();
    let full = core::mem::size_of::<MapHeader>();
    if b.len() < MAP_HEADER_FIXED || b.len() > full {
        return None;
    }
    // SAFETY: `MapHeader: Wire` (no padding, every bit pattern valid), `b.len()` ≤ its size
    // was checked, and the source and the local value do not overlap.
    unsafe {
        core::ptr::copy_nonoverlapping(
            b.as_ptr(),
            (&mut h as *mut MapHeader).cast::<u8>(),
            b.len(),
        );
    }
    let k = (h.expected_lists as usize).min(h.list_transit_ns.len());
    (b.len() == MAP_HEADER_FIXED + 8 * k).then_some(h)
}

/// A global map's objects from the wire (the header's own count is in the payload struct,
/// so the byte length decides, bounded by the capacity).
pub fn read_map_objects(b: &[u8], out: &mut [MapObject]) -> Option<usize> {
    read_slice(b, out, GLOBAL_MAP_CAPACITY)
}

/// Maps a CLOCK_MONOTONIC stamp of the sending host into this host's CLOCK_MONOTONIC,
/// assuming both hosts' CLOCK_REALTIME are synchronised (PTP/chrony; docs/multihost.md):
/// the sender sent its REALTIME and MONOTONIC readings of one moment, this host knows its own.
/// 0 (no stamp) stays 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StampMap {
    /// (sender REALTIME − sender MONOTONIC) − (our REALTIME − our MONOTONIC), ns.
    pub offset_ns: i128,
}

impl StampMap {
    pub fn new(
        sender_real_ns: u64,
        sender_mono_ns: u64,
        local_real_ns: u64,
        local_mono_ns: u64,
    ) -> Self {
        let sender = sender_real_ns as i128 - sender_mono_ns as i128;
        let local = local_real_ns as i128 - local_mono_ns as i128;
        Self {
            offset_ns: sender - local,
        }
    }

    pub fn map(&self, t: u64) -> u64 {
        if t == 0 {
            return 0;
        }
        (t as i128 + self.offset_ns).clamp(1, u64::MAX as i128) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_map_header_crosses_with_its_fleets_transit_times_only() {
        let mut h = MapHeader {
            frame: 7,
            expected_lists: 5,
            received_lists: 4,
            ..Default::default()
        };
        h.list_transit_ns[..5].copy_from_slice(&[1, 2, 0, 4, 5]);
        let b = map_header_bytes(&h);
        assert_eq!(b.len(), MAP_HEADER_FIXED + 40);
        assert!(b.len() < 300, "{}", b.len());
        let back = read_map_header(b).unwrap();
        assert_eq!(bytes_of(&[back]), bytes_of(&[h]));
        // A length that does not match its own expected_lists, or past the header, is refused.
        assert!(read_map_header(&b[..b.len() - 8]).is_none());
        assert!(read_map_header(&b[..MAP_HEADER_FIXED - 1]).is_none());
        let mut long = b.to_vec();
        long.extend_from_slice(&[0; 8]);
        assert!(read_map_header(&long).is_none());
        assert!(read_map_header(&vec![0; core::mem::size_of::<MapHeader>() + 1]).is_none());
        // A header claiming more vehicles than the array holds sends the whole array.
        let all = MapHeader {
            expected_lists: u32::MAX,
            ..Default::default()
        };
        assert_eq!(
            map_header_bytes(&all).len(),
            core::mem::size_of::<MapHeader>()
        );
        assert!(read_map_header(map_header_bytes(&all)).is_some());
    }

    #[test]
    fn headers_and_lists_round_trip_and_bad_lengths_are_refused() {
        let h = FrameHeader {
            count: 2,
            vehicle_id: 3,
            ..FrameHeader::new(9, 42, 1_000)
        };
        assert_eq!(read::<FrameHeader>(bytes_of(&[h])), Some(h));
        assert_eq!(read::<FrameHeader>(&bytes_of(&[h])[1..]), None);
        let objs = [
            ObjectMsg {
                score: 0.5,
                id: 0,
                ..Default::default()
            },
            ObjectMsg {
                score: 0.9,
                id: 1,
                ..Default::default()
            },
        ];
        let mut out = [ObjectMsg::default(); OBJECT_LIST_CAPACITY];
        assert_eq!(read_objects(&h, bytes_of(&objs), &mut out), Some(2));
        assert_eq!(&out[..2], &objs);
        // Count and bytes disagree; a partial element; more than the capacity.
        let one = FrameHeader { count: 1, ..h };
        assert_eq!(read_objects(&one, bytes_of(&objs), &mut out), None);
        assert_eq!(read_objects(&h, &bytes_of(&objs)[..50], &mut out), None);
        let many = vec![ObjectMsg::default(); OBJECT_LIST_CAPACITY + 1];
        let big = FrameHeader {
            count: many.len() as u32,
            ..h
        };
        assert_eq!(read_objects(&big, bytes_of(&many), &mut out), None);
    }

    #[test]
    fn stamps_map_between_monotonic_clocks_through_realtime() {
        // Sender: REALTIME 1000 s at MONOTONIC 10 s; here: REALTIME 1000 s at MONOTONIC 500 s.
        let s = 1_000_000_000u64;
        let m = StampMap::new(1000 * s, 10 * s, 1000 * s, 500 * s);
        assert_eq!(
            m.map(9 * s),
            499 * s,
            "one second before the send, on our clock"
        );
        assert_eq!(m.map(0), 0, "no stamp stays no stamp");
        let same = StampMap::new(5, 3, 7, 5);
        assert_eq!(same.map(123), 123);
    }
}
