//! A little-endian CDR serializer (XCDR1 `PLAIN_CDR_LE`), the encoding ROS 2's rmw layers put on
//! the wire and `ros2 bag` records (MCAP message encoding `cdr`):
//! - a 4-byte encapsulation header `00 01 00 00`;
//! - each primitive aligned to its own size, counted from the end of that header;
//! - a string as a `u32` length that includes the terminating NUL, the bytes, then the NUL;
//! - a sequence as a `u32` element count, then the elements.
//!
//! The writer keeps its buffer between messages ([`CdrWriter::begin`] clears it), so a channel
//! that owns one allocates only when a message is larger than any before it.

/// Bytes of the encapsulation header (representation id 0x0001 = CDR_LE, options 0).
pub const ENCAPSULATION_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// A reusable CDR (little-endian) message buffer.
#[derive(Debug, Default, Clone)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    pub fn new() -> Self {
        Self::default()
    }

    /// Starts a new message: clears the buffer (keeping its capacity) and writes the header.
    pub fn begin(&mut self) -> &mut Self {
        self.buf.clear();
        self.buf.extend_from_slice(&ENCAPSULATION_LE);
        self
    }

    /// The message so far, header included.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    /// Pads with zeros so the next `n`-byte primitive starts at a multiple of `n` past the
    /// header.
    fn align(&mut self, n: usize) {
        let at = self.buf.len().saturating_sub(ENCAPSULATION_LE.len());
        let pad = (n - at % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u8(&mut self, v: u8) -> &mut Self {
        self.buf.push(v);
        self
    }

    pub fn bool(&mut self, v: bool) -> &mut Self {
        self.u8(v as u8)
    }

    pub fn i32(&mut self, v: i32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f32(&mut self, v: f32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A string: u32 length with the NUL, the bytes, the NUL.
    pub fn string(&mut self, s: &str) -> &mut Self {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// The count that starts a sequence; its elements follow.
    pub fn seq_len(&mut self, n: usize) -> &mut Self {
        self.u32(n as u32)
    }

    /// A `uint8[]` sequence: count, then the bytes as they are.
    pub fn bytes(&mut self, b: &[u8]) -> &mut Self {
        self.seq_len(b.len());
        self.buf.extend_from_slice(b);
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: [u8; 4] = ENCAPSULATION_LE;

    fn with_header(body: &[u8]) -> Vec<u8> {
        let mut v = H.to_vec();
        v.extend_from_slice(body);
        v
    }

    #[test]
    fn a_time_is_two_little_endian_words_after_the_header() {
        // builtin_interfaces/Time { sec: 1, nanosec: 500 }
        let mut w = CdrWriter::new();
        w.begin().i32(1).u32(500);
        assert_eq!(
            w.as_bytes(),
            with_header(&[0x01, 0, 0, 0, 0xf4, 0x01, 0, 0])
        );
        // Negative numbers are two's complement.
        w.begin().i32(-2);
        assert_eq!(w.as_bytes(), with_header(&[0xfe, 0xff, 0xff, 0xff]));
    }

    #[test]
    fn alignment_counts_from_the_end_of_the_header() {
        // u8 7, then f64 1.0: 7 pad bytes (offset 1 → 8), 1.0 = 0x3FF0_0000_0000_0000.
        let mut w = CdrWriter::new();
        w.begin().u8(7).f64(1.0);
        assert_eq!(
            w.as_bytes(),
            with_header(&[7, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xf0, 0x3f])
        );
        // bool, then f32 0.5 (0x3F00_0000): 3 pad bytes.
        w.begin().bool(true).f32(0.5);
        assert_eq!(w.as_bytes(), with_header(&[1, 0, 0, 0, 0, 0, 0, 0x3f]));
        // An aligned f64 needs no padding: u32 at 0..4, u32 at 4..8, f64 at 8.
        w.begin().u32(1).u32(2).f64(-2.0);
        assert_eq!(
            w.as_bytes(),
            with_header(&[1, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0xc0])
        );
    }

    #[test]
    fn strings_carry_their_nul_in_the_length() {
        // std_msgs/Header { stamp: { sec: 1, nanosec: 500 }, frame_id: "world" }
        let mut w = CdrWriter::new();
        w.begin().i32(1).u32(500).string("world");
        assert_eq!(
            w.as_bytes(),
            with_header(&[
                1, 0, 0, 0, 0xf4, 1, 0, 0, 6, 0, 0, 0, b'w', b'o', b'r', b'l', b'd', 0
            ])
        );
        // "ab" then u32 5: the string ends at offset 7, one pad byte.
        w.begin().string("ab").u32(5);
        assert_eq!(
            w.as_bytes(),
            with_header(&[3, 0, 0, 0, b'a', b'b', 0, 0, 5, 0, 0, 0])
        );
        // The empty string is its length 1 and the NUL.
        w.begin().string("");
        assert_eq!(w.as_bytes(), with_header(&[1, 0, 0, 0, 0]));
    }

    #[test]
    fn sequences_are_a_count_then_the_elements() {
        // uint8[] {1, 2, 3}, then bool true: no padding before a byte.
        let mut w = CdrWriter::new();
        w.begin().bytes(&[1, 2, 3]).bool(true);
        assert_eq!(w.as_bytes(), with_header(&[3, 0, 0, 0, 1, 2, 3, 1]));
        // float64[] {0.0} after a u8: the count aligns to 4, the element to 8.
        w.begin().u8(9).seq_len(1).f64(0.0);
        assert_eq!(
            w.as_bytes(),
            with_header(&[9, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
        );
        // An empty sequence is its count.
        w.begin().seq_len(0);
        assert_eq!(w.as_bytes(), with_header(&[0, 0, 0, 0]));
    }

    #[test]
    fn begin_reuses_the_buffer() {
        let mut w = CdrWriter::new();
        w.begin().bytes(&[0u8; 1000]);
        let cap = w.buf.capacity();
        w.begin().u32(1);
        assert_eq!(w.as_bytes(), with_header(&[1, 0, 0, 0]));
        assert_eq!(w.buf.capacity(), cap);
    }
}
