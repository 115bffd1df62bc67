//! Protobuf encoding of the messages of `run.mcap` that are most of its cost, written
//! straight into the log's buffer:
//!
//! - the point lists of `foxglove.ImageAnnotations` (a few hundred points a step), from
//!   wherever the points are (no list is collected first). prost spends about 170 instructions
//!   on a `foxglove.Point2` (length pass and encoding pass at three levels of nesting), this
//!   loop about 20. Every other field of a list is encoded by prost, and its `points` follow
//!   them: protobuf readers accept fields in any order, so the message decodes to the same
//!   value (tested against prost's decoder below, and by `mcap-check` against the official
//!   schemas);
//! - `servoweights.ServoWeights`, from the step's weight rows. The derived encoder gives every
//!   nested row a buffer of its own, grown from empty (16 reallocations a step for 4 planes);
//!   this one writes the same bytes (tested below) without allocating.

use crate::vision::WeightRow;
use foxglove::schemas::{ImageAnnotations, PointsAnnotation};
use foxglove::Encode;

/// Wire tags (field number << 3 | wire type): `ImageAnnotations.points` (2, length-delimited),
/// `PointsAnnotation.points` (3, length-delimited), `Point2.x` and `.y` (1 and 2, 64-bit).
const ANNOTATION_POINTS: u8 = 2 << 3 | 2;
const POINTS: u8 = 3 << 3 | 2;
const X: u8 = 1 << 3 | 1;
const Y: u8 = 2 << 3 | 1;

type Error = <ImageAnnotations as Encode>::Error;

/// Appends one entry of `ImageAnnotations.points`: the fields of `list` (whose own `points`
/// must be empty) and then the points that `fill` pushes, so that a message can be encoded
/// straight from where its points are, without collecting them first. An `ImageAnnotations`
/// of point lists only is the concatenation of its entries.
pub fn encode_list(
    buf: &mut Vec<u8>,
    list: &PointsAnnotation,
    fill: impl FnOnce(&mut Points),
) -> Result<(), Error> {
    debug_assert!(list.points.is_empty(), "the points come separately");
    buf.push(ANNOTATION_POINTS);
    // The entry's length is known once it is written: it goes in front of it then (one move
    // of the entry, cheaper than a pass over the points to count them first).
    let start = buf.len();
    list.encode(buf)?;
    fill(&mut Points(buf));
    insert_length(buf, start);
    Ok(())
}

/// The points of a list being encoded by [`encode_list`].
pub struct Points<'a>(&'a mut Vec<u8>);

impl Points<'_> {
    /// Appends the point `(x, y)`.
    #[inline]
    pub fn push(&mut self, x: f64, y: f64) {
        let buf = &mut *self.0;
        // proto3 leaves out fields at their default value, as prost does.
        if x != 0.0 && y != 0.0 {
            // One fixed-size copy a point.
            let mut wire = [0u8; 20];
            wire[0] = POINTS;
            wire[1] = 18;
            wire[2] = X;
            wire[3..11].copy_from_slice(&x.to_le_bytes());
            wire[11] = Y;
            wire[12..20].copy_from_slice(&y.to_le_bytes());
            buf.extend_from_slice(&wire);
        } else {
            let at = buf.len();
            buf.extend_from_slice(&[POINTS, 0]);
            for (tag, v) in [(X, x), (Y, y)] {
                if v != 0.0 {
                    buf.push(tag);
                    buf.extend_from_slice(&v.to_le_bytes());
                }
            }
            buf[at + 1] = (buf.len() - at - 2) as u8;
        }
    }
}

/// Inserts at `start` the varint length of `buf[start..]` (a length-delimited field's body).
fn insert_length(buf: &mut Vec<u8>, start: usize) {
    let mut prefix = [0u8; 10];
    let n = varint_into(&mut prefix, (buf.len() - start) as u64);
    let end = buf.len();
    buf.extend_from_slice(&prefix[..n]);
    buf.copy_within(start..end, start + n);
    buf[start..start + n].copy_from_slice(&prefix[..n]);
}

/// Writes `v` as a varint at the start of `out`: its length.
fn varint_into(out: &mut [u8; 10], mut v: u64) -> usize {
    let mut n = 0;
    while v >= 0x80 {
        out[n] = v as u8 | 0x80;
        v >>= 7;
        n += 1;
    }
    out[n] = v as u8;
    n + 1
}

fn varint(buf: &mut Vec<u8>, v: u64) {
    let mut bytes = [0u8; 10];
    let n = varint_into(&mut bytes, v);
    buf.extend_from_slice(&bytes[..n]);
}

/// Appends the [`ServoWeights`](super::mcap_log::ServoWeights) message of `rows` (a row's
/// plane named by `names`): the bytes of its derived encoder, which writes every field, in
/// field order (`plane` 1, the seven numbers 2-8 as 64-bit floats, `points` 9 and `selected`
/// 10 as varints).
pub fn encode_weights(buf: &mut Vec<u8>, rows: &[WeightRow], names: &[String]) {
    const ROW: u8 = 1 << 3 | 2;
    const NAME: u8 = 1 << 3 | 2;
    const POINT_COUNT: u8 = 9 << 3;
    const SELECTED: u8 = 10 << 3;
    for w in rows {
        let name = names[w.plane].as_bytes();
        buf.push(ROW);
        let start = buf.len();
        buf.push(NAME);
        varint(buf, name.len() as u64);
        buf.extend_from_slice(name);
        let numbers = w.numbers();
        for (field, v) in (2u8..).zip(numbers) {
            let mut wire = [0u8; 9];
            wire[0] = field << 3 | 1;
            wire[1..].copy_from_slice(&v.to_le_bytes());
            buf.extend_from_slice(&wire);
        }
        buf.push(POINT_COUNT);
        varint(buf, w.points as u32 as u64);
        buf.extend_from_slice(&[SELECTED, w.selected as u8]);
        insert_length(buf, start);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::schemas::{points_annotation, Color, Point2, Timestamp};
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
                encode_list(&mut buf, list, |out| {
                    for p in &points {
                        out.push(p.x, p.y);
                    }
                })
                .unwrap();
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
        encode_list(&mut buf, &head, |_| {}).unwrap();
        let decoded = ImageAnnotations::decode(&buf[..]).unwrap();
        assert_eq!(decoded.points, vec![head]);
    }

    /// The bytes of the derived encoder, for rows with zero, negative zero, NaN, infinite and
    /// random numbers, `points` past one varint byte, and names long enough (and rows too) for
    /// two-byte length prefixes.
    #[test]
    fn weights_are_the_bytes_of_the_derived_encoder() {
        use crate::log::mcap_log::{PlaneWeight, ServoWeights};
        let specials = [0.0, -0.0, f64::NAN, f64::INFINITY, -1.5e-300, 1e300];
        let mut state = 0x2545_F491_4F6C_DD1D_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let number = |next: &mut dyn FnMut() -> u64| match next() % 3 {
            0 => specials[next() as usize % specials.len()],
            _ => (next() as f64 / u64::MAX as f64 - 0.5) * 10f64.powi((next() % 20) as i32 - 10),
        };
        let names: Vec<String> = ["A", "", "ramp", &"x".repeat(130), &"é".repeat(70)]
            .iter()
            .map(|s| s.to_string())
            .collect();
        for case in 0..200 {
            let rows: Vec<WeightRow> = (0..case % 7)
                .map(|_| WeightRow {
                    plane: next() as usize % names.len(),
                    lambda: number(&mut next),
                    w_reproj: number(&mut next),
                    w_det: number(&mut next),
                    w_area: number(&mut next),
                    reproj_err: number(&mut next),
                    det: number(&mut next),
                    area_rate: number(&mut next),
                    points: [0, 1, 127, 128, 300, 1 << 20][next() as usize % 6],
                    selected: next() % 2 == 0,
                })
                .collect();
            let message = ServoWeights {
                planes: rows
                    .iter()
                    .map(|w| PlaneWeight {
                        plane: names[w.plane].clone(),
                        lambda: w.lambda,
                        w_reproj: w.w_reproj,
                        w_det: w.w_det,
                        w_area: w.w_area,
                        reproj_err: w.reproj_err,
                        det: w.det,
                        area_rate: w.area_rate,
                        points: w.points as u32,
                        selected: w.selected,
                    })
                    .collect(),
            };
            let mut expected = Vec::new();
            message.encode(&mut expected).unwrap();
            let mut buf = vec![9u8];
            encode_weights(&mut buf, &rows, &names);
            assert_eq!(buf[1..], expected[..], "case {case}: {rows:?}");
        }
    }
}

#[cfg(test)]
mod schema_tests {
    use crate::vision::WeightRow;

    /// The field names of a protobuf message in its descriptor, in field order: the message's
    /// `DescriptorProto` starts with its name (tag 1, length-delimited: `0a`, length, name),
    /// then each field is a `FieldDescriptorProto` (tag 2) whose first entry is its name.
    fn field_names(descriptor: &[u8], message: &str) -> Vec<String> {
        let mut key = vec![0x0a, message.len() as u8];
        key.extend_from_slice(message.as_bytes());
        key.push(0x12);
        let at = descriptor
            .windows(key.len())
            .position(|w| w == key)
            .expect("the message is in its descriptor");
        let mut names = Vec::new();
        let mut i = at + key.len() - 1;
        // Fields: tag 2 of DescriptorProto, length-delimited (0x12), then the field's bytes.
        while i + 1 < descriptor.len() && descriptor[i] == 0x12 {
            let len = descriptor[i + 1] as usize;
            let field = &descriptor[i + 2..i + 2 + len];
            assert_eq!(field[0], 0x0a, "a field starts with its name");
            let name_len = field[1] as usize;
            names.push(String::from_utf8(field[2..2 + name_len].to_vec()).unwrap());
            i += 2 + len;
        }
        names
    }

    /// `/weights`' schema names its fields as `weights.csv` names its columns, in that order.
    #[test]
    fn the_weights_schema_has_the_columns_of_weights_csv() {
        use foxglove::Encode;
        let schema = crate::log::mcap_log::PlaneWeight::get_schema().expect("a schema");
        assert_eq!(field_names(&schema.data, "PlaneWeight"), WeightRow::COLUMNS);
    }
}
