//! Open-addressing hash from a packed coordinate (`u32` linear grid index) to
//! a row index, with key and value packed into one `u64` slot.
//!
//! Fibonacci hashing, linear probing, load factor ≤ 1/2. `reset` only clears
//! the prefix of the slot array in use, and the array is kept across frames,
//! so after warm-up nothing is allocated.

const EMPTY: u64 = u64::MAX;
const FIB: u64 = 0x9E37_79B9_7F4A_7C15;
const MIN_CAPACITY: usize = 64;

/// The largest key the table accepts (`u32::MAX` marks an empty slot).
pub const MAX_KEY: u32 = u32::MAX - 1;

#[derive(Debug, Clone, Default)]
pub struct CoordHash {
    slots: Vec<u64>,
    /// Slots in use: a power of two, ≤ `slots.len()`.
    capacity: usize,
    shift: u32,
    len: usize,
    /// Kept for rehashing on growth without allocating after warm-up.
    scratch: Vec<u64>,
}

impl CoordHash {
    pub fn new() -> Self {
        let mut h = Self::default();
        h.reset(0);
        h
    }

    /// Empties the table, sized for about `expected` entries.
    pub fn reset(&mut self, expected: usize) {
        let cap = (expected.max(1) * 2).next_power_of_two().max(MIN_CAPACITY);
        if self.slots.len() < cap {
            self.slots.resize(cap, EMPTY);
        }
        self.capacity = cap;
        self.shift = 64 - cap.trailing_zeros();
        self.slots[..cap].fill(EMPTY);
        self.len = 0;
    }

    #[inline]
    pub fn len(&self) -> usize {
        self.len
    }

    #[inline]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    #[inline]
    fn home(&self, key: u32) -> usize {
        ((key as u64).wrapping_mul(FIB) >> self.shift) as usize
    }

    /// The value stored for `key`, if any.
    #[inline]
    pub fn get(&self, key: u32) -> Option<u32> {
        let mask = self.capacity - 1;
        let mut i = self.home(key);
        loop {
            // SAFETY-free: `i` is masked into `..capacity` ≤ `slots.len()`.
            let s = self.slots[i];
            if s == EMPTY {
                return None;
            }
            if (s >> 32) as u32 == key {
                return Some(s as u32);
            }
            i = (i + 1) & mask;
        }
    }

    /// Returns `(value, inserted)`: the existing value for `key`, or `value`
    /// after inserting it. `key` must be ≤ [`MAX_KEY`].
    #[inline]
    pub fn get_or_insert(&mut self, key: u32, value: u32) -> (u32, bool) {
        debug_assert!(key <= MAX_KEY);
        if (self.len + 1) * 2 > self.capacity {
            self.grow();
        }
        let mask = self.capacity - 1;
        let mut i = self.home(key);
        loop {
            let s = self.slots[i];
            if s == EMPTY {
                self.slots[i] = ((key as u64) << 32) | value as u64;
                self.len += 1;
                return (value, true);
            }
            if (s >> 32) as u32 == key {
                return (s as u32, false);
            }
            i = (i + 1) & mask;
        }
    }

    #[cold]
    fn grow(&mut self) {
        let old_cap = self.capacity;
        self.scratch.clear();
        self.scratch.extend(
            self.slots[..old_cap]
                .iter()
                .copied()
                .filter(|&s| s != EMPTY),
        );
        let n = self.scratch.len();
        self.reset(old_cap); // doubles: reset sizes for 2× expected
        let scratch = std::mem::take(&mut self.scratch);
        for &s in &scratch {
            self.get_or_insert((s >> 32) as u32, s as u32);
        }
        self.scratch = scratch;
        debug_assert_eq!(self.len, n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::collections::HashMap;

    #[test]
    fn matches_std_hashmap_with_growth() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut h = CoordHash::new();
        for round in 0..3 {
            h.reset(10); // deliberately too small: forces growth
            let mut reference = HashMap::new();
            for v in 0..5000u32 {
                let key = rng.random_range(0..20_000u32);
                let want = *reference.entry(key).or_insert(v);
                let (got, inserted) = h.get_or_insert(key, v);
                assert_eq!(got, want, "round {round}");
                assert_eq!(inserted, want == v);
            }
            assert_eq!(h.len(), reference.len());
            for key in 0..20_000u32 {
                assert_eq!(h.get(key), reference.get(&key).copied());
            }
        }
    }

    #[test]
    fn max_key_is_storable() {
        let mut h = CoordHash::new();
        h.get_or_insert(MAX_KEY, 7);
        h.get_or_insert(0, 1);
        assert_eq!(h.get(MAX_KEY), Some(7));
        assert_eq!(h.get(0), Some(1));
        assert_eq!(h.get(5), None);
    }
}
