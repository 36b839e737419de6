//! Reading a fuzz input as a stream of fields, and payloads from raw bytes.

use invs_msgs::{
    FrameHeader, GlobalMap, LAYOUT_HASH, MapHeader, ObjectList, TeacherList, UploadHeader,
};

/// A cursor over the input; reads past the end give zeros (so every input is a valid stream).
#[derive(Debug, Clone)]
pub struct Input<'a> {
    rest: &'a [u8],
}

impl<'a> Input<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Self { rest: data }
    }
    pub fn is_empty(&self) -> bool {
        self.rest.is_empty()
    }
    /// Up to `n` bytes.
    pub fn take(&mut self, n: usize) -> &'a [u8] {
        let (a, b) = self.rest.split_at(n.min(self.rest.len()));
        self.rest = b;
        a
    }
    pub fn u8(&mut self) -> u8 {
        self.take(1).first().copied().unwrap_or(0)
    }
    pub fn u16(&mut self) -> u16 {
        let mut b = [0u8; 2];
        let t = self.take(2);
        b[..t.len()].copy_from_slice(t);
        u16::from_le_bytes(b)
    }
    pub fn u64(&mut self) -> u64 {
        let mut b = [0u8; 8];
        let t = self.take(8);
        b[..t.len()].copy_from_slice(t);
        u64::from_le_bytes(b)
    }
    /// A `T` from the next `size_of::<T>()` bytes (zero-padded).
    pub fn pod<T: Plain>(&mut self) -> Box<T> {
        pod_from_bytes(self.take(size_of::<T>()))
    }
}

/// Payload types for which every byte pattern is a valid value.
///
/// # Safety
/// `#[repr(C)]` (or primitive) with only integer and float fields, arrays of them, and no
/// padding that matters: any bytes make a valid value.
pub unsafe trait Plain: Sized {}
// SAFETY: `#[repr(C)]` structs of u32/u64/f32/f64 and arrays of them (runtime/msgs).
unsafe impl Plain for FrameHeader {}
// SAFETY: as above.
unsafe impl Plain for MapHeader {}
// SAFETY: as above.
unsafe impl Plain for UploadHeader {}
// SAFETY: as above.
unsafe impl Plain for ObjectList {}
// SAFETY: as above.
unsafe impl Plain for GlobalMap {}
// SAFETY: as above.
unsafe impl Plain for TeacherList {}
// SAFETY: as above.
unsafe impl Plain for invs_msgs::ObjectMsg {}
// SAFETY: as above.
unsafe impl Plain for invs_msgs::MapObject {}
// SAFETY: as above.
unsafe impl Plain for invs_msgs::TeacherObject {}

/// What a subscriber would see if the shared memory held `bytes` (zero after them): the value
/// is built on the heap (lists are 10–24 KB).
pub fn pod_from_bytes<T: Plain>(bytes: &[u8]) -> Box<T> {
    let layout = std::alloc::Layout::new::<T>();
    // SAFETY: `T` is not zero-sized (every payload has fields); all-zero bytes are a valid `T`
    // (`Plain`), so the zeroed allocation is an initialised `T` that `Box` may own.
    let mut b = unsafe {
        let p = std::alloc::alloc_zeroed(layout).cast::<T>();
        if p.is_null() {
            std::alloc::handle_alloc_error(layout);
        }
        Box::from_raw(p)
    };
    let n = bytes.len().min(size_of::<T>());
    // SAFETY: `n` bytes fit in the `T` and any bytes are a valid `T` (`Plain`).
    unsafe {
        std::ptr::copy_nonoverlapping(bytes.as_ptr(), (&mut *b as *mut T).cast::<u8>(), n);
    }
    b
}

/// `v` reduced modulo `m` when its top bit is clear, else kept as it is: half the values fall in
/// the range a peer really sends, half are arbitrary.
pub fn tame_u64(v: u64, m: u64) -> u64 {
    if v >> 63 == 0 { v % m } else { v }
}

pub fn tame_u32(v: u32, m: u32) -> u32 {
    if v >> 31 == 0 { v % m } else { v }
}

/// The run of the fuzzed peers.
pub const RUN: u64 = 7;

/// A frame header from the input under this build's layout hash (arbitrary bytes with a valid
/// layout hash), with run, frame, times and vehicle mostly in range; 1 in 256 keeps a foreign
/// layout hash and half keep an arbitrary run id.
pub fn frame_header(inp: &mut Input<'_>, vehicle: u32) -> FrameHeader {
    let mut h = *inp.pod::<FrameHeader>();
    if h.layout_hash & 0xff != 0xff {
        h.layout_hash = LAYOUT_HASH;
    }
    if h.run_id >> 63 == 0 {
        h.run_id = RUN;
    }
    h.frame = tame_u64(h.frame, 8);
    h.capture_ns = tame_u64(h.capture_ns, 1 << 40);
    h.send_ns = tame_u64(h.send_ns, 1 << 40);
    h.scenario_frame = tame_u32(h.scenario_frame, 64);
    if h.vehicle_id >> 31 == 0 {
        h.vehicle_id = vehicle;
    }
    h
}

/// A float from one byte, `lo + b · step` (structured values), or, after the flag byte 0xff, a
/// raw f32 (NaN, infinities, huge values).
pub fn float(inp: &mut Input<'_>, lo: f32, step: f32) -> f32 {
    match inp.u8() {
        0xff => {
            let mut b = [0u8; 4];
            let t = inp.take(4);
            b[..t.len()].copy_from_slice(t);
            f32::from_le_bytes(b)
        }
        v => lo + v as f32 * step,
    }
}

/// A box `[cx, cy, cz, l, w, h, yaw, score]` in a vehicle's detection region, mostly sensible.
pub fn box_values(inp: &mut Input<'_>) -> [f32; 8] {
    [
        float(inp, 0.0, 0.4),
        float(inp, -40.0, 0.32),
        float(inp, -2.0, 0.02),
        float(inp, 0.0, 0.04),
        float(inp, 0.0, 0.02),
        float(inp, 0.0, 0.02),
        float(inp, -3.2, 0.025),
        float(inp, 0.0, 1.0 / 250.0),
    ]
}
