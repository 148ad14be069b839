//! Counter-based random streams.
//!
//! Every random entity (a tracer, a particle insertion slot, a placement
//! attempt) owns a [`CounterRng`]: a 64-bit key derived from the scene seed, a
//! stream kind and the entity id, plus a 64-bit counter. The numbers are the
//! Philox-2×64-10 block cipher applied to the counter under the key (Salmon et
//! al., SC'11, "Parallel random numbers: as easy as 1, 2, 3"), which passes
//! BigCrush and makes distinct keys statistically independent streams. So:
//!
//! * results do not depend on which thread advances which entity;
//! * the whole state is 16 bytes (a buffered generator per tracer would cost
//!   about 300 bytes), and it checkpoints exactly;
//! * one block gives two 64-bit words, which the ziggurat (`ziggurat.rs`)
//!   turns into two normals nearly always (a word is rejected with
//!   probability 1.5 %; the stream then supplies more words).

use serde::{Deserialize, Serialize};

/// Stream kinds, so that the same entity id gives independent streams for
/// different purposes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum StreamKind {
    Tracer = 1,
    Insertion = 2,
    InitialFill = 3,
    TracerBinding = 4,
    Analysis = 5,
    /// The tracer state bound to one particle (duct mean flow), by particle id.
    ParticleTracer = 6,
    /// Random insertion at the inflow of a duct scene, by step.
    DuctInsertion = 7,
    /// The radius of a particle with a size spread, by particle id.
    ParticleSize = 8,
    /// The radii of the reservoir's pattern with a size spread.
    PatternSize = 9,
    Test = 99,
}

/// A counter-based Philox-2×64-10 stream: 16 bytes of state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct CounterRng {
    key: u64,
    counter: u64,
}

const PHILOX_M: u64 = 0xD2B7_4407_B1CE_6E93;
const PHILOX_W: u64 = 0x9E37_79B9_7F4A_7C15;

#[inline(always)]
fn mulhilo(a: u64, b: u64) -> (u64, u64) {
    let p = (a as u128) * (b as u128);
    ((p >> 64) as u64, p as u64)
}

/// SplitMix64 finaliser: a good 64-bit mixing bijection, used to derive keys.
#[inline]
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The Philox-2×64-10 block function.
#[inline(always)]
pub fn philox2x64(counter: [u64; 2], key: u64) -> [u64; 2] {
    let (mut x0, mut x1) = (counter[0], counter[1]);
    let mut k = key;
    for _ in 0..10 {
        let (hi, lo) = mulhilo(PHILOX_M, x0);
        x0 = hi ^ k ^ x1;
        x1 = lo;
        k = k.wrapping_add(PHILOX_W);
    }
    [x0, x1]
}

/// Convert 53 high bits to a uniform in [0, 1).
#[inline(always)]
fn to_unit(w: u64) -> f64 {
    (w >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

impl CounterRng {
    /// The stream of entity `id` of kind `kind` under the scene `seed`.
    pub fn new(seed: u64, kind: StreamKind, id: u64) -> Self {
        let key = mix64(mix64(seed ^ 0x6475_6374_6d69_7800) ^ mix64((kind as u64) << 48 ^ id));
        Self { key, counter: 0 }
    }

    /// The whole state, key and counter (to move a stream to another
    /// process; see [`CounterRng::from_state`]).
    pub fn state(&self) -> [u64; 2] {
        [self.key, self.counter]
    }

    /// The stream whose state is `state` (from [`CounterRng::state`]).
    pub fn from_state(state: [u64; 2]) -> Self {
        Self {
            key: state[0],
            counter: state[1],
        }
    }

    /// Number of blocks drawn so far.
    pub fn position(&self) -> u64 {
        self.counter
    }

    /// Jump to block `pos` (a stream can be positioned anywhere in O(1)).
    pub fn set_position(&mut self, pos: u64) {
        self.counter = pos;
    }

    /// Two independent 64-bit words (one Philox block).
    #[inline(always)]
    pub fn next_block(&mut self) -> [u64; 2] {
        let c = self.counter;
        self.counter = c.wrapping_add(1);
        philox2x64([c, 0x6475_6374], self.key)
    }

    /// One 64-bit word (uses a whole block; prefer `next_block` in hot loops).
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.next_block()[0]
    }

    /// A uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        to_unit(self.next_block()[0])
    }

    /// Two uniforms in [0, 1) from one block.
    #[inline]
    pub fn uniform_pair(&mut self) -> [f64; 2] {
        let b = self.next_block();
        [to_unit(b[0]), to_unit(b[1])]
    }

    /// An integer uniform in 0..n (n > 0), by multiply-shift (bias < n/2^64).
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        ((self.next_block()[0] as u128 * n as u128) >> 64) as u64
    }

    /// `K` consecutive blocks, computed side by side (the ten rounds of
    /// the `K` ciphers are independent, so the processor overlaps their
    /// multiplications): the same words as `K` calls of `next_block`.
    #[inline(always)]
    pub fn next_blocks<const K: usize>(&mut self) -> [[u64; 2]; K] {
        let c = self.counter;
        self.counter = c.wrapping_add(K as u64);
        let mut x = [[0u64; 2]; K];
        for (j, b) in x.iter_mut().enumerate() {
            *b = [c.wrapping_add(j as u64), 0x6475_6374];
        }
        let mut k = self.key;
        for _ in 0..10 {
            for b in x.iter_mut() {
                let (hi, lo) = mulhilo(PHILOX_M, b[0]);
                *b = [hi ^ k ^ b[1], lo];
            }
            k = k.wrapping_add(PHILOX_W);
        }
        x
    }

    /// The ziggurat's slow path for word `w` (a rejected fast draw, 1.5 %
    /// of words), with the further words it needs from `spare` and then
    /// from the stream.
    #[cold]
    #[inline(never)]
    fn normal_slow(&mut self, w: u64, spare: &mut Option<u64>) -> f64 {
        let mut buf = [0u64; 2];
        let mut left = 0usize;
        let mut more = || {
            if let Some(s) = spare.take() {
                return s;
            }
            if left == 0 {
                buf = self.next_block();
                left = 2;
            }
            left -= 1;
            buf[1 - left]
        };
        crate::ziggurat::normal_from(w, &mut more)
    }

    /// Two independent standard normals (the ziggurat on one block's two
    /// words; rarely more blocks).
    #[inline(always)]
    pub fn normal_pair(&mut self) -> [f64; 2] {
        self.normals::<2>()
    }

    /// One standard normal (a block's first word; its second serves a
    /// rejection).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        self.normals::<1>()[0]
    }

    /// Fill `out` with standard normals: ⌈len/2⌉ blocks computed side by
    /// side per eight normals (an odd count's last word serves the first
    /// rejection), so that the 1 + 2D normals of a tracer step cost about
    /// one block's latency.
    #[inline]
    pub fn fill_normals(&mut self, out: &mut [f64]) {
        for chunk in out.chunks_mut(8) {
            match chunk.len() {
                1 => chunk.copy_from_slice(&self.normals::<1>()),
                2 => chunk.copy_from_slice(&self.normals::<2>()),
                3 => chunk.copy_from_slice(&self.normals::<3>()),
                4 => chunk.copy_from_slice(&self.normals::<4>()),
                5 => chunk.copy_from_slice(&self.normals::<5>()),
                6 => chunk.copy_from_slice(&self.normals::<6>()),
                7 => chunk.copy_from_slice(&self.normals::<7>()),
                _ => chunk.copy_from_slice(&self.normals::<8>()),
            }
        }
    }

    /// `N` ≤ 8 standard normals, as `fill_normals` draws them (the same
    /// words and numbers), with the count known to the compiler: the hot
    /// path of a tracer step is then straight-line code.
    #[inline(always)]
    pub fn normals<const N: usize>(&mut self) -> [f64; N] {
        const { assert!(N >= 1 && N <= 8, "one to eight normals at a time") };
        let mut words = [0u64; 8];
        match N.div_ceil(2) {
            1 => words[..2].copy_from_slice(&self.next_block()),
            2 => words[..4].copy_from_slice(self.next_blocks::<2>().as_flattened()),
            3 => words[..6].copy_from_slice(self.next_blocks::<3>().as_flattened()),
            _ => words.copy_from_slice(self.next_blocks::<4>().as_flattened()),
        }
        let mut out = [0.0; N];
        let mut slow = 0u32;
        for (j, o) in out.iter_mut().enumerate() {
            let i = (words[j] & 0xff) as usize;
            let u = crate::ziggurat::signed_unit(words[j]);
            *o = u * crate::ziggurat::layer_edge(i);
            if u.abs() >= crate::ziggurat::safe_ratio(i) {
                slow |= 1 << j;
            }
        }
        if slow != 0 {
            let spare = (N % 2 == 1).then(|| words[N]);
            self.redo_slow(&mut out, &words, slow, spare);
        }
        out
    }

    /// The rejected draws of a batch (bit j of `slow` for normal j), in
    /// order, by the whole method.
    #[cold]
    #[inline(never)]
    fn redo_slow(&mut self, out: &mut [f64], words: &[u64; 8], slow: u32, mut spare: Option<u64>) {
        for (j, o) in out.iter_mut().enumerate() {
            if slow & (1 << j) != 0 {
                *o = self.normal_slow(words[j], &mut spare);
            }
        }
    }
}

/// rand 0.10's generator traits, so that `rand` and `rand_distr` samplers
/// draw from a counter-based stream with its key and position (and so its
/// independence of the thread count) kept. Every call takes one Philox
/// block: `next_u64` its first word, `next_u32` that word's high half,
/// `fill_bytes` 8 bytes per block.
impl rand::TryRng for CounterRng {
    type Error = std::convert::Infallible;

    #[inline]
    fn try_next_u32(&mut self) -> Result<u32, Self::Error> {
        Ok((self.next_block()[0] >> 32) as u32)
    }

    #[inline]
    fn try_next_u64(&mut self) -> Result<u64, Self::Error> {
        Ok(self.next_block()[0])
    }

    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Self::Error> {
        for chunk in dst.chunks_mut(8) {
            let w = self.next_block()[0].to_le_bytes();
            chunk.copy_from_slice(&w[..chunk.len()]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rand_distr_samplers_draw_from_the_stream() {
        use rand::{Rng, RngExt};
        use rand_distr::{Distribution, StandardNormal};
        let mut a = CounterRng::new(5, StreamKind::Test, 3);
        let mut b = a;
        // The trait's words are the stream's words, at the same position.
        assert_eq!(Rng::next_u64(&mut a), b.next_u64());
        assert_eq!(a.position(), 1);
        // The ziggurat normal on the stream has the normal's moments.
        assert_standard_normal(400_000, || StandardNormal.sample(&mut a));
        // And rand's uniform sampling works on it.
        let u: f64 = a.random();
        assert!((0.0..1.0).contains(&u));
        // A positioned stream gives the same draws wherever it is used.
        let mut c = CounterRng::new(5, StreamKind::Test, 3);
        c.set_position(a.position());
        let x: f64 = StandardNormal.sample(&mut a);
        let y: f64 = StandardNormal.sample(&mut c);
        assert_eq!(x.to_bits(), y.to_bits());
    }

    #[test]
    fn philox_known_answer() {
        // Random123 known-answer test for philox2x64_10: counter = key = 0.
        let k0 = {
            let (mut x0, mut x1) = (0u64, 0u64);
            let mut k = 0u64;
            for _ in 0..10 {
                let (hi, lo) = mulhilo(PHILOX_M, x0);
                x0 = hi ^ k ^ x1;
                x1 = lo;
                k = k.wrapping_add(PHILOX_W);
            }
            [x0, x1]
        };
        assert_eq!(k0, [0xca00a0459843d731, 0x66c24222c9a845b5]);
        assert_eq!(philox2x64([0, 0], 0), k0);
        assert_eq!(
            philox2x64([0xffffffffffffffff, 0xffffffffffffffff], 0xffffffffffffffff),
            [0x65b021d60cd8310f, 0x4d02f3222f86df20]
        );
    }

    /// Mean, variance and fourth moment of `n` draws within five standard
    /// errors of the standard normal's 0, 1 and 3.
    fn assert_standard_normal(n: usize, mut draw: impl FnMut() -> f64) {
        let (mut s1, mut s2, mut s4) = (0.0, 0.0, 0.0);
        for _ in 0..n {
            let x = draw();
            s1 += x;
            s2 += x * x;
            s4 += x * x * x * x;
        }
        let nf = n as f64;
        assert!((s1 / nf).abs() < 5.0 / nf.sqrt(), "mean {}", s1 / nf);
        assert!(
            (s2 / nf - 1.0).abs() < 5.0 * (2.0 / nf).sqrt(),
            "var {}",
            s2 / nf
        );
        assert!(
            (s4 / nf - 3.0).abs() < 5.0 * (96.0 / nf).sqrt(),
            "m4 {}",
            s4 / nf
        );
    }

    #[test]
    fn normals_have_unit_moments() {
        let mut r = CounterRng::new(7, StreamKind::Test, 0);
        let mut pair = [0.0; 2];
        let mut k = 2;
        assert_standard_normal(400_000, || {
            if k == 2 {
                pair = r.normal_pair();
                k = 0;
            }
            k += 1;
            pair[k - 1]
        });
    }

    #[test]
    fn streams_are_independent_and_positionable() {
        let mut a = CounterRng::new(1, StreamKind::Tracer, 0);
        let mut b = CounterRng::new(1, StreamKind::Tracer, 1);
        let n = 100_000;
        let mut c = 0.0;
        for _ in 0..n {
            c += a.normal() * b.normal();
        }
        assert!((c / n as f64).abs() < 5.0 / (n as f64).sqrt());
        let mut x = CounterRng::new(3, StreamKind::Tracer, 9);
        let first: Vec<u64> = (0..10).map(|_| x.next_u64()).collect();
        x.set_position(5);
        assert_eq!(x.next_u64(), first[5]);
    }
}
