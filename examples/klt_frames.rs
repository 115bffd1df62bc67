//! Frames of known motion for comparing servo's tracker with OpenCV's on the same pixels
//! (docs/images.md, "Against OpenCV"): `cargo run --release --example klt_frames -- SCENE DIR`
//! writes, for 12 seeded random motions about the scene's goal (one control period of a twist
//! of up to 0.15 m/s and 0.3 rad/s from a pose within 5 cm and 0.1 rad of the goal), the two
//! noise-free frames `K-0.png`, `K-1.png`, and `tracks.csv`: per pair and feature seen in both,
//! its true pixels in both frames and where servo's tracker put it (empty when lost), in
//! servo's pixel convention (the top-left pixel's centre at 0.5).

use rand::{Rng, SeedableRng};
use servo::geometry::{exp_se3, Twist};
use servo::scene::Scene;
use servo::world::{Camera, Frame};
use std::io::Write;
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let [_, scene, dir] = &args[..] else {
        return Err("usage: klt_frames SCENE.toml DIR".into());
    };
    let scene = Scene::load(Path::new(scene))?
        .with("[sensor]\nkind = \"klt\"\nread_noise = 0.0\nfull_well = 0.0\nexposure_s = 0.0\n")?;
    let dir = Path::new(dir);
    std::fs::create_dir_all(dir)?;
    let world = scene.world();
    let camera = *scene.true_camera();
    let mut photo = Camera::new(camera, scene.planes(), Default::default(), 0);
    let mut image = vec![0u8; camera.width as usize * camera.height as usize];
    let mut table = std::fs::File::create(dir.join("tracks.csv"))?;
    writeln!(table, "pair,feature,u0,v0,u1,v1,servo_u1,servo_v1")?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for pair in 0..12 {
        let start = *scene.world_from_goal()
            * exp_se3(&Twist::from_array(std::array::from_fn(|k| {
                rng.gen_range(-1.0..1.0) * if k < 3 { 0.05 } else { 0.1 }
            })));
        let motion = Twist::from_array(std::array::from_fn(|k| {
            rng.gen_range(-1.0..1.0) * if k < 3 { 0.15 } else { 0.3 }
        }));
        let next = start * exp_se3(&(motion * 0.04));
        for (k, pose) in [start, next].iter().enumerate() {
            photo.shoot(pose, None, 0.0, 0.04, &mut image);
            let file = std::fs::File::create(dir.join(format!("{pair}-{k}.png")))?;
            let mut png = png::Encoder::new(file, camera.width, camera.height);
            png.set_color(png::ColorType::Grayscale);
            png.write_header()?.write_image_data(&image)?;
        }
        let mut sensor = scene.sensor();
        let mut frame = Frame::with_features(world.features().len());
        sensor.measure(&world, &start, &mut frame);
        sensor.measure(&world, &next, &mut frame);
        for f in 0..world.features().len() {
            let (Some(a), Some(b)) = (world.observe(&start, f), world.observe(&next, f)) else {
                continue;
            };
            let tracked =
                frame.measured.px[f].map_or(",".to_string(), |p| format!("{},{}", p.x, p.y));
            writeln!(
                table,
                "{pair},{f},{},{},{},{},{tracked}",
                a.x, a.y, b.x, b.y
            )?;
        }
    }
    println!("wrote 24 frames and tracks.csv in {}", dir.display());
    Ok(())
}
