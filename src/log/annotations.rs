//! Protobuf encoding of `foxglove.ImageAnnotations`, the largest messages of `run.mcap` (a few
//! hundred points a step). Its point lists are written here directly, from wherever the points
//! are (no list is collected first): prost spends about 170 instructions on a
//! `foxglove.Point2` (length pass and encoding pass at three levels of nesting), this loop
//! about 20. Every other field is encoded by prost, and the `points` fields follow them:
//! protobuf readers accept fields in any order, so the message decodes to the same value
//! (tested against prost's decoder below, and by `mcap-check` against the official schemas).

use foxglove::schemas::{ImageAnnotations, Point2, PointsAnnotation};
use foxglove::Encode;

/// Wire tags (field number << 3 | wire type): `ImageAnnotations.points` (2, length-delimited),
/// `PointsAnnotation.points` (3, length-delimited), `Point2.x` and `.y` (1 and 2, 64-bit).
const ANNOTATION_POINTS: u8 = 2 << 3 | 2;
const POINTS: u8 = 3 << 3 | 2;
const X: u8 = 1 << 3 | 1;
const Y: u8 = 2 << 3 | 1;

type Error = <ImageAnnotations as Encode>::Error;

/// Appends one entry of `ImageAnnotations.points`: the fields of `list` (whose own `points`
/// must be empty) and then `points`, so that a message can be encoded straight from where its
/// points are, without collecting them first. An `ImageAnnotations` of point lists only is
/// the concatenation of its entries.
pub fn encode_list(
    buf: &mut Vec<u8>,
    list: &PointsAnnotation,
    points: impl Iterator<Item = Point2> + Clone,
) -> Result<(), Error> {
    debug_assert!(list.points.is_empty(), "the points come separately");
    let head = Encode::encoded_len(list).unwrap_or(0);
    let body = head + points.clone().map(|p| 2 + point_len(&p)).sum::<usize>();
    buf.push(ANNOTATION_POINTS);
    varint(buf, body as u64);
    let start = buf.len();
    list.encode(buf)?;
    debug_assert_eq!(buf.len() - start, head);
    buf.reserve(body - head);
    for p in points {
        // One copy a point; proto3 leaves out fields at their default value, as prost does.
        let mut wire = [0u8; 20];
        let mut n = 2;
        for (tag, v) in [(X, p.x), (Y, p.y)] {
            if v != 0.0 {
                wire[n] = tag;
                wire[n + 1..n + 9].copy_from_slice(&v.to_le_bytes());
                n += 9;
            }
        }
        wire[0] = POINTS;
        wire[1] = (n - 2) as u8;
        buf.extend_from_slice(&wire[..n]);
    }
    Ok(())
}

/// Encoded length of a `Point2` (at most 18 bytes, so its length prefix is one byte).
fn point_len(p: &Point2) -> usize {
    9 * (p.x != 0.0) as usize + 9 * (p.y != 0.0) as usize
}

fn varint(buf: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        buf.push(v as u8 | 0x80);
        v >>= 7;
    }
    buf.push(v as u8);
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::schemas::{points_annotation, Color, Timestamp};
    use foxglove::Decode;

    fn list(points: Vec<Point2>, kind: points_annotation::Type) -> PointsAnnotation {
        PointsAnnotation {
            timestamp: Some(Timestamp::new(12, 345_678_901)),
            r#type: kind as i32,
            points,
            outline_color: Some(Color {
                r: 1.0,
                g: 0.2,
                b: 0.0,
                a: 1.0,
            }),
            thickness: 4.0,
            ..Default::default()
        }
    }

    /// Decodes to the message encoded, for point lists of every length (the length prefixes
    /// grow past one byte at 7 points), with zero coordinates (left out of the wire), negative
    /// zero, large and tiny values, and an empty list.
    #[test]
    fn decodes_to_the_message_encoded() {
        let values = [0.0, -0.0, 1.0, -3.5, 319.123456789, 1e300, 5e-324, f64::MAX];
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for n in [0usize, 1, 2, 6, 7, 8, 100, 1000, 20_000] {
            let points: Vec<Point2> = (0..n)
                .map(|_| Point2 {
                    x: values[next() as usize % values.len()],
                    y: values[next() as usize % values.len()] * (next() % 100) as f64,
                })
                .collect();
            let mut msg = ImageAnnotations {
                points: vec![
                    list(points.clone(), points_annotation::Type::Points),
                    list(
                        points.iter().rev().cloned().collect(),
                        points_annotation::Type::LineList,
                    ),
                ],
                ..Default::default()
            };
            let before = msg.clone();
            let mut buf = vec![7u8];
            for list in &mut msg.points {
                let points = std::mem::take(&mut list.points);
                encode_list(&mut buf, list, points.iter().copied()).unwrap();
            }
            let decoded = ImageAnnotations::decode(&buf[1..]).unwrap();
            assert_eq!(decoded, before, "{n} points");
            // Compare the bit patterns too (0.0 == -0.0): a negative zero is not left out.
            let bits = |m: &ImageAnnotations| -> Vec<(u64, u64)> {
                m.points
                    .iter()
                    .flat_map(|l| l.points.iter().map(|p| (p.x.to_bits(), p.y.to_bits())))
                    .collect()
            };
            let expected: Vec<(u64, u64)> = bits(&before)
                .into_iter()
                .map(|(x, y)| {
                    let zero = |b: u64| if b == (-0.0f64).to_bits() { 0 } else { b };
                    (zero(x), zero(y))
                })
                .collect();
            assert_eq!(bits(&decoded), expected);
        }
        // An empty list still has its fields.
        let mut buf = Vec::new();
        let head = list(Vec::new(), points_annotation::Type::Points);
        encode_list(&mut buf, &head, std::iter::empty()).unwrap();
        let decoded = ImageAnnotations::decode(&buf[..]).unwrap();
        assert_eq!(decoded.points, vec![head]);
    }
}
