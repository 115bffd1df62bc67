//! The image side of a scene: each plane's texture and the `[sensor]` table, validated, and
//! the features an image tracker detects in the goal image.

use super::build::{finite, non_negative, positive, root, Invalid};
use super::error::FieldPath;
use super::spec::{SensorSpec, TextureSpec};
use crate::geometry::Polygon;
use crate::model::{
    EsmParams, FeatureSource, KltParams, Pattern, Photometric, SensorKind, Texture,
};
use std::path::Path;

/// Largest texture image file read, bytes.
pub const MAX_TEXTURE_BYTES: u64 = 64 << 20;

/// Most pixels of a texture image (4096 x 4096).
pub const MAX_TEXTURE_PIXELS: u64 = 4096 * 4096;

/// Most pyramid levels of the tracker.
pub const MAX_LEVELS: u32 = 8;

/// Fewest template pixels a plane of the ESM tracker (its eight parameters and the
/// illumination's two need many more than ten).
pub const MIN_TEMPLATE_PIXELS: u32 = 50;

/// Most template pixels a plane of the ESM tracker.
pub const MAX_TEMPLATE_PIXELS: u32 = 100_000;

/// Largest tracking window side, pixels.
pub const MAX_WINDOW_PX: u32 = 63;

/// Most renders averaged for motion blur.
pub const MAX_BLUR_SAMPLES: u32 = 32;

/// Largest defocus standard deviation, pixels.
pub const MAX_DEFOCUS_PX: f64 = 20.0;

/// The texture of plane `index` (`at` its table) on `polygon`, files resolved in `dir`.
pub(super) fn texture(
    spec: Option<&TextureSpec>,
    at: &FieldPath,
    index: usize,
    polygon: &Polygon,
    dir: &Path,
) -> Result<Texture, Invalid> {
    let at = at.key("texture");
    let Some(t) = spec else {
        let flat = polygon.flat_vertices();
        let extent = flat
            .iter()
            .flat_map(|a| flat.iter().map(move |b| (a - b).norm()))
            .fold(0.0, f64::max);
        return Ok(Texture::Pattern {
            pattern: Pattern::Noise,
            scale_m: extent / 20.0,
            contrast: 0.8,
            seed: index as u64,
        });
    };
    match (&t.image, &t.pattern) {
        (Some(_), Some(_)) => Err((
            at.key("pattern"),
            "give either image (a file) or pattern, not both".into(),
        )),
        (None, None) => Err((
            at,
            "a texture is an image = \"FILE.png\" with size_m = [w, h], or a pattern = \
             \"noise\" | \"checker\" | \"blobs\" with scale_m"
                .into(),
        )),
        (Some(file), None) => {
            for key in ["scale_m", "contrast", "seed"] {
                let set = match key {
                    "scale_m" => t.scale_m.is_some(),
                    "contrast" => t.contrast.is_some(),
                    _ => t.seed.is_some(),
                };
                if set {
                    return Err((
                        at.key(key),
                        format!("{key} is a pattern's; an image texture takes size_m"),
                    ));
                }
            }
            let Some(size_m) = t.size_m else {
                return Err((
                    at.key("image"),
                    "an image texture needs size_m = [width, height], the metres it covers".into(),
                ));
            };
            for (i, v) in size_m.iter().enumerate() {
                positive(at.key("size_m").index(i), *v)?;
            }
            let (luma, width, height) = read_png(&dir.join(file)).map_err(|why| {
                (
                    at.key("image"),
                    format!("{}: {why}", dir.join(file).display()),
                )
            })?;
            Ok(Texture::Image {
                luma: luma.into(),
                width,
                height,
                size_m,
            })
        }
        (None, Some(name)) => {
            if t.size_m.is_some() {
                return Err((
                    at.key("size_m"),
                    "size_m is an image's; a pattern takes scale_m".into(),
                ));
            }
            let pattern = match name.as_str() {
                "noise" => Pattern::Noise,
                "checker" => Pattern::Checker,
                "blobs" => Pattern::Blobs,
                other => {
                    return Err((
                        at.key("pattern"),
                        format!(
                            "unknown pattern {other:?}: use \"noise\", \"checker\" or \"blobs\""
                        ),
                    ))
                }
            };
            let Some(scale_m) = t.scale_m else {
                return Err((
                    at.key("pattern"),
                    "a pattern needs scale_m, its period in metres".into(),
                ));
            };
            let scale_m = positive(at.key("scale_m"), scale_m)?;
            if scale_m > super::MAX_DISTANCE_M {
                return Err((
                    at.key("scale_m"),
                    format!("at most {} m, got {scale_m:?}", super::MAX_DISTANCE_M),
                ));
            }
            let contrast = positive(at.key("contrast"), t.contrast.unwrap_or(0.8))?;
            if contrast > 1.0 {
                return Err((at.key("contrast"), format!("at most 1, got {contrast}")));
            }
            Ok(Texture::Pattern {
                pattern,
                scale_m,
                contrast,
                seed: t.seed.unwrap_or(index as u64),
            })
        }
    }
}

/// The grey levels, width and height of a PNG file (colour turned to luma with Rec. 601's
/// weights, alpha dropped, 16 bits cut to 8).
fn read_png(path: &Path) -> Result<(Vec<u8>, u32, u32), String> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read the texture: {e}"))?;
    let mut bytes = Vec::new();
    file.take(MAX_TEXTURE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| format!("cannot read the texture: {e}"))?;
    if bytes.len() as u64 > MAX_TEXTURE_BYTES {
        return Err(format!(
            "a texture file of at most {} MB",
            MAX_TEXTURE_BYTES >> 20
        ));
    }
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let not_png = |e: png::DecodingError| format!("not a PNG image this reader decodes: {e}");
    let mut reader = decoder.read_info().map_err(not_png)?;
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    if width as u64 * height as u64 > MAX_TEXTURE_PIXELS {
        return Err(format!(
            "{width} x {height} pixels; a texture of at most {MAX_TEXTURE_PIXELS} pixels \
             (4096 x 4096)"
        ));
    }
    let mut buf = vec![0; reader.output_buffer_size()];
    let frame = reader.next_frame(&mut buf).map_err(not_png)?;
    let data = &buf[..frame.buffer_size()];
    let (channels, colour) = match frame.color_type {
        png::ColorType::Grayscale => (1, false),
        png::ColorType::GrayscaleAlpha => (2, false),
        png::ColorType::Rgb => (3, true),
        png::ColorType::Rgba => (4, true),
        png::ColorType::Indexed => return Err("an indexed PNG the reader did not expand".into()),
    };
    let luma = data
        .chunks_exact(channels)
        .map(|p| {
            if colour {
                (0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64).round() as u8
            } else {
                p[0]
            }
        })
        .collect();
    Ok((luma, width, height))
}

/// `[sensor]`, validated: what measures the features.
pub(super) fn sensor(spec: Option<&SensorSpec>) -> Result<SensorKind, Invalid> {
    let Some(s) = spec else {
        return Ok(SensorKind::Points);
    };
    let at = root("sensor");
    let esm = match s.kind.as_str() {
        "points" => return Ok(SensorKind::Points),
        "klt" => false,
        "esm" => true,
        other => {
            return Err((
                at.key("kind"),
                format!("unknown sensor {other:?}: use \"points\", \"klt\" or \"esm\""),
            ))
        }
    };
    // A field of the other tracker, set away from its default, would be silently unused.
    let default = SensorSpec::default();
    let klt_only = [
        ("levels", s.levels != default.levels),
        (
            "fb_threshold_px",
            s.fb_threshold_px != default.fb_threshold_px,
        ),
        ("min_eigen", s.min_eigen != default.min_eigen),
    ];
    let esm_only = [
        (
            "pixels_per_plane",
            s.pixels_per_plane != default.pixels_per_plane,
        ),
        (
            "min_correlation",
            s.min_correlation != default.min_correlation,
        ),
        ("min_visible", s.min_visible != default.min_visible),
    ];
    let (others, theirs) = if esm {
        (&klt_only, "klt")
    } else {
        (&esm_only, "esm")
    };
    if let Some((key, _)) = others.iter().find(|(_, set)| *set) {
        return Err((
            at.key(key),
            format!(
                "{key} is the {theirs} tracker's, unused by kind = {:?}: remove it",
                s.kind
            ),
        ));
    }
    let features = match s.features.as_str() {
        "scene" => FeatureSource::Scene,
        "detected" => {
            if s.features_per_plane < super::MIN_PLANE_FEATURES as u32 {
                return Err((
                    at.key("features_per_plane"),
                    format!(
                        "at least {} (a homography's points), got {}",
                        super::MIN_PLANE_FEATURES,
                        s.features_per_plane
                    ),
                ));
            }
            if s.features_per_plane as usize > super::MAX_PLANE_FEATURES {
                return Err((
                    at.key("features_per_plane"),
                    format!("at most {}", super::MAX_PLANE_FEATURES),
                ));
            }
            FeatureSource::Detected {
                per_plane: s.features_per_plane as usize,
                min_spacing_px: s.min_spacing_px,
            }
        }
        other => {
            return Err((
                at.key("features"),
                format!("unknown feature source {other:?}: use \"scene\" or \"detected\""),
            ))
        }
    };
    if s.window_px % 2 == 0 || !(3..=MAX_WINDOW_PX).contains(&s.window_px) {
        return Err((
            at.key("window_px"),
            format!(
                "an odd side from 3 to {MAX_WINDOW_PX} pixels, got {}",
                s.window_px
            ),
        ));
    }
    if !(1..=MAX_LEVELS).contains(&s.levels) {
        return Err((
            at.key("levels"),
            format!("from 1 to {MAX_LEVELS} pyramid levels, got {}", s.levels),
        ));
    }
    if !(1..=1000).contains(&s.iterations) {
        return Err((
            at.key("iterations"),
            format!("from 1 to 1000, got {}", s.iterations),
        ));
    }
    let photometric = photometric(s)?;
    if esm {
        if !(MIN_TEMPLATE_PIXELS..=MAX_TEMPLATE_PIXELS).contains(&s.pixels_per_plane) {
            return Err((
                at.key("pixels_per_plane"),
                format!(
                    "from {MIN_TEMPLATE_PIXELS} to {MAX_TEMPLATE_PIXELS} template pixels a \
                     plane, got {}",
                    s.pixels_per_plane
                ),
            ));
        }
        finite(at.key("min_correlation"), &[s.min_correlation])?;
        if !(s.min_correlation > -1.0 && s.min_correlation < 1.0) {
            return Err((
                at.key("min_correlation"),
                format!(
                    "a correlation above -1 and below 1, got {}",
                    s.min_correlation
                ),
            ));
        }
        finite(at.key("min_visible"), &[s.min_visible])?;
        if !(s.min_visible > 0.0 && s.min_visible <= 1.0) {
            return Err((
                at.key("min_visible"),
                format!(
                    "a share of the template above 0 and at most 1, got {}",
                    s.min_visible
                ),
            ));
        }
        return Ok(SensorKind::Esm(EsmParams {
            features,
            window_px: s.window_px as usize,
            iterations: s.iterations as usize,
            pixels_per_plane: s.pixels_per_plane as usize,
            min_correlation: s.min_correlation,
            min_visible: s.min_visible,
            redetect: s.redetect,
            photometric,
        }));
    }
    Ok(SensorKind::Klt(KltParams {
        features,
        window_px: s.window_px as usize,
        levels: s.levels as usize,
        iterations: s.iterations as usize,
        fb_threshold_px: positive(at.key("fb_threshold_px"), s.fb_threshold_px)?,
        min_eigen: non_negative(at.key("min_eigen"), s.min_eigen)?,
        redetect: s.redetect,
        photometric,
    }))
}

/// `[sensor]`'s photometric effects, validated.
fn photometric(s: &SensorSpec) -> Result<Photometric, Invalid> {
    let at = root("sensor");
    if !(1..=MAX_BLUR_SAMPLES).contains(&s.blur_samples) {
        return Err((
            at.key("blur_samples"),
            format!("from 1 to {MAX_BLUR_SAMPLES}, got {}", s.blur_samples),
        ));
    }
    let defocus = non_negative(at.key("defocus_sigma_px"), s.defocus_sigma_px)?;
    if defocus > MAX_DEFOCUS_PX {
        return Err((
            at.key("defocus_sigma_px"),
            format!("at most {MAX_DEFOCUS_PX} pixels, got {defocus}"),
        ));
    }
    finite(at.key("gain_amplitude"), &[s.gain_amplitude])?;
    if !(0.0..1.0).contains(&s.gain_amplitude) {
        return Err((
            at.key("gain_amplitude"),
            format!(
                "from 0 to below 1 (a relative change), got {}",
                s.gain_amplitude
            ),
        ));
    }
    Ok(Photometric {
        read_noise: non_negative(at.key("read_noise"), s.read_noise)?,
        full_well: non_negative(at.key("full_well"), s.full_well)?,
        gain_amplitude: s.gain_amplitude,
        gain_period_s: positive(at.key("gain_period_s"), s.gain_period_s)?,
        defocus_sigma_px: defocus,
        exposure_s: non_negative(at.key("exposure_s"), s.exposure_s)?,
        blur_samples: s.blur_samples as usize,
    })
}
