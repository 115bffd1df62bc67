//! The bytes of `features.csv` on their way to the file, its largest log (a row a feature a
//! step): rows assembled in place in a block of memory and written out 64 KB at a time.
//!
//! Each piece of a row is copied as a fixed-size block ([`Piece`]), longer than the piece: the
//! bytes past its end are overwritten by the next piece, and a row costs no call to `memcpy`
//! (a `BufWriter` makes one a field, ten a row). Pixel coordinates are written with six
//! decimals straight into the block ([`micro_text`]).

use std::io::{self, Write};

/// Bytes a block holds before it is written out.
const BLOCK: usize = 1 << 16;

/// Room past [`BLOCK`]: a row starts below `BLOCK` ([`RowBlock::start_row`]), so do the
/// pieces that follow a long one ([`append`]), and a row's short pieces, numbers and bytes
/// (fewer than 250 bytes with the padding of the fixed-size copies and numbers) stay within
/// this much.
const SLACK: usize = 512;

/// Longest piece copied as a fixed-size block; longer ones are copied by length.
const PIECE: usize = 32;

/// A short byte string padded to [`PIECE`] bytes, or a longer one.
#[derive(Debug, Clone)]
pub enum Piece {
    Short([u8; PIECE], usize),
    Long(Vec<u8>),
}

impl Piece {
    pub fn new(bytes: &[u8]) -> Self {
        if bytes.len() <= PIECE {
            let mut padded = [0; PIECE];
            padded[..bytes.len()].copy_from_slice(bytes);
            Piece::Short(padded, bytes.len())
        } else {
            Piece::Long(bytes.to_vec())
        }
    }
}

/// `"00"` to `"99"`.
const TWO_DIGITS: &[u8; 200] = b"\
0001020304050607080910111213141516171819202122232425262728293031323334353637383940414243444546474849\
5051525354555657585960616263646566676869707172737475767778798081828384858687888990919293949596979899";

/// Rows in assembly, and the file they go to.
pub struct RowBlock<W: Write> {
    bytes: Box<[u8]>,
    len: usize,
    out: W,
    exact: zmij::Buffer,
}

impl<W: Write> RowBlock<W> {
    pub fn new(out: W) -> Self {
        Self {
            bytes: vec![0; BLOCK + SLACK].into_boxed_slice(),
            len: 0,
            out,
            exact: zmij::Buffer::new(),
        }
    }

    /// To be called before each row: writes the block out once it is full.
    pub fn start_row(&mut self) -> io::Result<()> {
        if self.len >= BLOCK {
            self.flush()?;
        }
        Ok(())
    }

    /// Appends a byte (after [`RowBlock::start_row`], at most [`SLACK`] bytes a row in short
    /// pieces, numbers and bytes).
    pub fn byte(&mut self, b: u8) {
        self.bytes[self.len] = b;
        self.len += 1;
    }

    /// Appends `piece` (a long one may first write the block out).
    pub fn piece(&mut self, piece: &Piece) -> io::Result<()> {
        match piece {
            Piece::Short(padded, n) => {
                self.bytes[self.len..self.len + PIECE].copy_from_slice(padded);
                self.len += n;
                Ok(())
            }
            Piece::Long(bytes) => append(&mut self.bytes, &mut self.len, &mut self.out, bytes),
        }
    }

    /// Appends `v` as [`micro_text`] writes it.
    pub fn micro(&mut self, v: f64) -> io::Result<()> {
        match put_micro(&mut self.bytes, self.len, v) {
            Some(end) => {
                self.len = end;
                Ok(())
            }
            None => {
                let exact = self.exact.format(v).as_bytes();
                append(&mut self.bytes, &mut self.len, &mut self.out, exact)
            }
        }
    }

    /// Writes out what the block holds and flushes the file.
    pub fn flush(&mut self) -> io::Result<()> {
        self.out.write_all(&self.bytes[..self.len])?;
        self.len = 0;
        self.out.flush()
    }
}

/// `v` with six decimals, `-12.345678`: `|v| 10^6` (in floating point) rounded to the nearest
/// integer, ties to even, so within one unit of the last decimal of the exact value; no sign
/// when that integer is 0. A value without such a form (not finite, or `|v| 10^6 >= 2^52`) in
/// the shortest form that reads back to it (`zmij`: `NaN`, `inf`). For the fields formatted
/// once.
pub fn micro_text(v: f64) -> Vec<u8> {
    let mut b = [0; 19];
    match put_micro(&mut b, 0, v) {
        Some(end) => b[..end].to_vec(),
        None => zmij::Buffer::new().format(v).as_bytes().to_vec(),
    }
}

/// Writes `v` as [`micro_text`] does into `b` from `at` (at most 19 bytes: the text and
/// padding after it), returns where the text ends; `None` for a value without a six-decimal
/// form. The text goes straight to `b` in three stores, whatever its number of digits below
/// 10^4: the sign, the integer part (four padded digits shifted by the leading zeros) and the
/// point with the decimals. Nothing is assembled in memory and read back: a wide load of bytes
/// just stored one by one waits for the stores to reach the cache.
fn put_micro(b: &mut [u8], at: usize, v: f64) -> Option<usize> {
    // 2^52: adding it to `x` in [0, 2^52) rounds `x` to an integer (to nearest, ties to even),
    // left in the low bits of the sum's mantissa.
    const ROUND: f64 = 4_503_599_627_370_496.0;
    let scaled = v.abs() * 1e6;
    // Also false for NaN.
    let fixed = scaled < ROUND;
    if !fixed {
        return None;
    }
    let n = (scaled + ROUND).to_bits() - ROUND.to_bits();
    let (whole, fraction) = (n / 1_000_000, n % 1_000_000);
    let pair = |p: u64| {
        let i = 2 * p as usize;
        [TWO_DIGITS[i], TWO_DIGITS[i + 1]]
    };
    b[at] = b'-';
    let mut end = at + (v < 0.0 && n != 0) as usize;
    if whole < 10_000 {
        let digits =
            1 + (whole >= 10) as usize + (whole >= 100) as usize + (whole >= 1000) as usize;
        let ([a, b1], [c, d]) = (pair(whole / 100), pair(whole % 100));
        let padded = u32::from_le_bytes([a, b1, c, d]) >> (8 * (4 - digits));
        b[end..end + 4].copy_from_slice(&padded.to_le_bytes());
        end += digits;
    } else {
        let digits = whole.ilog10() as usize + 1;
        let mut rest = whole;
        for k in (end..end + digits).rev() {
            b[k] = b'0' + (rest % 10) as u8;
            rest /= 10;
        }
        end += digits;
    }
    let ([a, b1], [c, d], [e, f]) = (
        pair(fraction / 10_000),
        pair(fraction / 100 % 100),
        pair(fraction % 100),
    );
    b[end..end + 8].copy_from_slice(&[b'.', a, b1, c, d, e, f, 0]);
    Some(end + 7)
}

/// Appends `data` to the block `bytes[..len]` (`BLOCK + SLACK` long) and leaves less than
/// [`BLOCK`] in it, so that the rest of a row's short pieces and numbers fit: the block is
/// written out first when `data` would reach into the slack, and after when it is full
/// (`data` longer than a block goes straight to `out`).
fn append<W: Write>(bytes: &mut [u8], len: &mut usize, out: &mut W, data: &[u8]) -> io::Result<()> {
    if *len + data.len() > BLOCK {
        out.write_all(&bytes[..*len])?;
        *len = 0;
        if data.len() > BLOCK {
            return out.write_all(data);
        }
    }
    bytes[*len..*len + data.len()].copy_from_slice(data);
    *len += data.len();
    if *len >= BLOCK {
        out.write_all(&bytes[..*len])?;
        *len = 0;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// `v` through a block, checked against [`micro_text`].
    fn micro(v: f64) -> String {
        let mut block = RowBlock::new(Vec::new());
        block.micro(v).unwrap();
        block.flush().unwrap();
        assert_eq!(block.out, micro_text(v));
        String::from_utf8(block.out).unwrap()
    }

    #[test]
    fn micro_writes_six_decimals_and_falls_back_to_the_exact_form() {
        assert_eq!(micro(0.0), "0.000000");
        assert_eq!(micro(-0.0), "0.000000");
        assert_eq!(micro(-0.0000004), "0.000000");
        assert_eq!(micro(-0.0000006), "-0.000001");
        // Ties to even: these products with 10^6 round to 0.5, 1.5, 2.5 and 12000002.5 exactly.
        assert_eq!(micro(0.5e-6), "0.000000");
        assert_eq!(micro(1.5e-6), "0.000002");
        assert_eq!(micro(2.5e-6), "0.000002");
        assert_eq!(micro(12.0000025), "12.000002");
        assert_eq!(micro(178.22654059094657), "178.226541");
        assert_eq!(micro(-12.5), "-12.500000");
        assert_eq!(micro(9.9999996), "10.000000");
        assert_eq!(micro(1234567.0000001), "1234567.000000");
        assert_eq!(micro(-4_000_000_000.5), "-4000000000.500000");
        assert_eq!(micro(4_600_000_000.0), "4600000000.0");
        assert_eq!(micro(f64::NAN), "NaN");
        assert_eq!(micro(f64::INFINITY), "inf");
        assert_eq!(micro(-1e300), "-1e+300");
    }

    #[test]
    fn pieces_of_any_length_and_full_blocks_reach_the_file_in_order() {
        let mut block = RowBlock::new(Vec::new());
        let short = Piece::new(b",7,A,");
        let long = Piece::new(&[b'x'; 3 * BLOCK]);
        let mut expected = Vec::new();
        for row in 0..30_000 {
            block.start_row().unwrap();
            block.piece(&short).unwrap();
            block.micro(row as f64 * 0.25).unwrap();
            block.byte(b'\n');
            expected.extend_from_slice(format!(",7,A,{:.6}\n", row as f64 * 0.25).as_bytes());
            if row % 10_000 == 0 {
                block.piece(&long).unwrap();
                expected.extend_from_slice(&[b'x'; 3 * BLOCK]);
            }
        }
        block.flush().unwrap();
        assert!(block.out == expected);
    }

    proptest! {
        /// The text reads back within half a micro-unit and a rounding of the value.
        #[test]
        fn micro_reads_back_within_half_a_micro_unit(v in -1e7f64..1e7) {
            let text = micro(v);
            let back: f64 = text.parse().unwrap();
            prop_assert!((back - v).abs() <= 0.5e-6 + 4e-9, "{v} -> {text}");
            let decimals = text.split('.').nth(1).unwrap();
            prop_assert_eq!(decimals.len(), 6);
        }
    }
}
