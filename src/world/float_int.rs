//! Small integers held in `f32`: truncation, and the integer a float holds, in float and bit
//! arithmetic, exact on `[0, 2^23)`. The compiler keeps a loop of these in vector registers,
//! where Rust's float-to-integer conversion (saturating, NaN to 0) is done one lane at a time.

/// `2^23`: a float in `[2^23, 2^24)` is an integer, its mantissa's bits that integer's.
const TWO_POW_23: f32 = 8_388_608.0;

/// `x as i32 as f32` for `x` in `[0, 2^23)`: `x` rounded to the nearest integer by adding and
/// taking away `2^23`, less one where that rounded up.
#[inline(always)]
pub(super) fn truncate(x: f32) -> f32 {
    let nearest = (x + TWO_POW_23) - TWO_POW_23;
    if nearest > x {
        nearest - 1.0
    } else {
        nearest
    }
}

/// The integer `i` a float holds, for `i` in `[0, 2^23)`: the mantissa of `i + 2^23`.
#[inline(always)]
pub(super) fn integer(i: f32) -> u32 {
    (i + TWO_POW_23).to_bits() - TWO_POW_23.to_bits()
}

/// The largest integer the two functions are exact up to (excluded).
pub(super) const EXACT_BELOW: usize = 1 << 23;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn they_agree_with_the_conversions_on_integers_and_between_them() {
        let mut x = 0.0f32;
        let mut checked = 0;
        while (x as usize) < EXACT_BELOW {
            for y in [
                x,
                x + 0.25,
                x + 0.5,
                x + 0.75,
                f32::from_bits(x.to_bits() + 1),
            ] {
                if (y as usize) < EXACT_BELOW {
                    assert_eq!(truncate(y), y as i32 as f32, "{y}");
                    assert_eq!(integer(truncate(y)), y as u32, "{y}");
                    checked += 1;
                }
            }
            x = (x * 1.37 + 1.0).floor();
        }
        // Every integer below 2^16 and its neighbours, exhaustively.
        for i in 0..1u32 << 16 {
            let y = i as f32;
            for z in [
                y,
                f32::from_bits(y.to_bits().saturating_sub(1)),
                f32::from_bits(y.to_bits() + 1),
            ] {
                assert_eq!(truncate(z), z as i32 as f32, "{z}");
            }
            assert_eq!(integer(y), i);
        }
        assert!(checked > 100);
    }
}
