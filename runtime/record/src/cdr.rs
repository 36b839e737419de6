//! A little-endian CDR serializer (XCDR1 `PLAIN_CDR_LE`), the encoding ROS 2's rmw layers put on
//! the wire and `ros2 bag` records (MCAP message encoding `cdr`):
//! - a 4-byte encapsulation header `00 01 00 00`;
//! - each primitive aligned to its own size, counted from the end of that header;
//! - a string as a `u32` length that includes the terminating NUL, the bytes, then the NUL;
//! - a sequence as a `u32` element count, then the elements.
//!
//! The writer keeps its buffer between messages ([`CdrWriter::begin`] clears it), so a channel
//! that owns one allocates only when a message is larger than any before it.
//!
//! [`CdrReader`] reads the same layout back (little- or big-endian, as its encapsulation header
//! says), for messages that come from elsewhere: a ROS 2 bag's PointCloud2 (`crate::pointcloud2`).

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

/// Representation id of big-endian plain CDR (`00 00`).
const CDR_BE: [u8; 2] = [0x00, 0x00];
/// Representation id of little-endian plain CDR (`00 01`).
const CDR_LE: [u8; 2] = [0x00, 0x01];

/// Why a CDR message could not be read.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CdrError {
    #[error("the message ends at byte {len}: {what} needs bytes {at}..{end}")]
    Truncated {
        what: &'static str,
        at: usize,
        end: usize,
        len: usize,
    },
    #[error(
        "encapsulation {0:02x?} is not plain CDR (00 00 big-endian or 00 01 little-endian); \
         XCDR2 and parameter lists are not read"
    )]
    Encapsulation([u8; 2]),
    #[error("a string at byte {at} has length 0 (it must count its NUL) or does not end in NUL")]
    BadString { at: usize },
    #[error("a string at byte {at} is not UTF-8")]
    NotUtf8 { at: usize },
}

/// Reads one CDR message: the encapsulation header, then primitives aligned as the writer
/// aligns them (to their size, counted from the end of the header).
#[derive(Debug, Clone)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    /// Next byte to read (an index into `buf`, header included).
    at: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// Checks the encapsulation header and starts after it.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < ENCAPSULATION_LE.len() {
            return Err(CdrError::Truncated {
                what: "the encapsulation header",
                at: 0,
                end: ENCAPSULATION_LE.len(),
                len: buf.len(),
            });
        }
        let id = [buf[0], buf[1]];
        let little = match id {
            CDR_LE => true,
            CDR_BE => false,
            _ => return Err(CdrError::Encapsulation(id)),
        };
        Ok(Self {
            buf,
            at: ENCAPSULATION_LE.len(),
            little,
        })
    }

    /// Whether the message is little-endian (its header says so).
    pub fn is_little_endian(&self) -> bool {
        self.little
    }

    /// Bytes not read yet.
    pub fn remaining(&self) -> usize {
        self.buf.len() - self.at
    }

    fn align(&mut self, n: usize) {
        let off = self.at - ENCAPSULATION_LE.len();
        self.at += (n - off % n) % n;
    }

    fn take(&mut self, n: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.buf.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                what,
                at: self.at,
                end: self.at.saturating_add(n),
                len: self.buf.len(),
            });
        };
        let s = &self.buf[self.at..end];
        self.at = end;
        Ok(s)
    }

    fn word<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], CdrError> {
        self.align(N);
        let mut b: [u8; N] = self.take(N, what)?.try_into().expect("N bytes taken");
        if !self.little {
            b.reverse();
        }
        Ok(b)
    }

    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, what)?[0])
    }

    /// A bool: any non-zero byte is true.
    pub fn bool(&mut self, what: &'static str) -> Result<bool, CdrError> {
        Ok(self.u8(what)? != 0)
    }

    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        Ok(i32::from_le_bytes(self.word(what)?))
    }

    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        Ok(u32::from_le_bytes(self.word(what)?))
    }

    pub fn f32(&mut self, what: &'static str) -> Result<f32, CdrError> {
        Ok(f32::from_le_bytes(self.word(what)?))
    }

    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        Ok(f64::from_le_bytes(self.word(what)?))
    }

    /// A string: u32 length with the NUL, the bytes, the NUL.
    pub fn string(&mut self, what: &'static str) -> Result<&'a str, CdrError> {
        let n = self.u32(what)? as usize;
        let at = self.at;
        let b = self.take(n, what)?;
        let Some((&0, text)) = b.split_last() else {
            return Err(CdrError::BadString { at });
        };
        std::str::from_utf8(text).map_err(|_| CdrError::NotUtf8 { at })
    }

    /// The count that starts a sequence.
    pub fn seq_len(&mut self, what: &'static str) -> Result<usize, CdrError> {
        Ok(self.u32(what)? as usize)
    }

    /// A `uint8[]` sequence, borrowed from the message.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.seq_len(what)?;
        self.take(n, what)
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

    #[test]
    fn the_reader_reads_what_the_writer_wrote() {
        let mut w = CdrWriter::new();
        w.begin()
            .i32(-7)
            .u32(500)
            .string("velodyne")
            .u8(3)
            .f64(1.5)
            .bool(true)
            .f32(-0.25)
            .bytes(&[9, 8, 7])
            .string("")
            .seq_len(2);
        let mut r = CdrReader::new(w.as_bytes()).unwrap();
        assert!(r.is_little_endian());
        assert_eq!(r.i32("a").unwrap(), -7);
        assert_eq!(r.u32("b").unwrap(), 500);
        assert_eq!(r.string("c").unwrap(), "velodyne");
        assert_eq!(r.u8("d").unwrap(), 3);
        assert_eq!(r.f64("e").unwrap(), 1.5);
        assert!(r.bool("f").unwrap());
        assert_eq!(r.f32("g").unwrap(), -0.25);
        assert_eq!(r.bytes("h").unwrap(), &[9, 8, 7]);
        assert_eq!(r.string("i").unwrap(), "");
        assert_eq!(r.seq_len("j").unwrap(), 2);
        assert_eq!(r.remaining(), 0);
    }

    #[test]
    fn the_reader_reads_big_endian_messages() {
        // 00 00 header; u8 1, pad 3, u32 0x01020304 big-endian, f64 1.0 big-endian.
        let msg = [
            0, 0, 0, 0, 1, 0, 0, 0, 1, 2, 3, 4, 0x3f, 0xf0, 0, 0, 0, 0, 0, 0,
        ];
        let mut r = CdrReader::new(&msg).unwrap();
        assert!(!r.is_little_endian());
        assert_eq!(r.u8("a").unwrap(), 1);
        assert_eq!(r.u32("b").unwrap(), 0x0102_0304);
        assert_eq!(r.f64("c").unwrap(), 1.0);
    }

    #[test]
    fn the_reader_says_what_is_missing() {
        let mut w = CdrWriter::new();
        w.begin().u32(10); // a uint8[] of 10 with no bytes behind it
        let mut r = CdrReader::new(w.as_bytes()).unwrap();
        assert_eq!(
            r.bytes("data").unwrap_err(),
            CdrError::Truncated {
                what: "data",
                at: 8,
                end: 18,
                len: 8
            }
        );
        assert_eq!(
            CdrReader::new(&[0, 0x0a, 0, 0]).unwrap_err(),
            CdrError::Encapsulation([0, 0x0a])
        );
        assert!(matches!(
            CdrReader::new(&[0, 1]).unwrap_err(),
            CdrError::Truncated { .. }
        ));
        // A string whose last byte is not NUL.
        let msg = [0, 1, 0, 0, 2, 0, 0, 0, b'a', b'b'];
        let mut r = CdrReader::new(&msg).unwrap();
        assert_eq!(r.string("s").unwrap_err(), CdrError::BadString { at: 8 });
        // A length past the end does not overflow.
        let msg = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff];
        let mut r = CdrReader::new(&msg).unwrap();
        assert!(matches!(
            r.string("s").unwrap_err(),
            CdrError::Truncated { .. }
        ));
    }
}
