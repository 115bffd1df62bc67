//! `foxglove-layout.json` of a run folder: the shipped layout (`configs/foxglove-layout.json`)
//! with the weights plot made for the run's scene, one series a plane, picked from `/weights` by
//! its name (a message-path filter, `/weights.planes[:]{plane=="wall"}.lambda`), so that each
//! series follows its plane whatever the planes weighed at a step.

use crate::scene::Scene;
use serde_json::{json, Value};

/// The shipped layout, the same for every scene.
pub const SHIPPED: &str = include_str!("../../configs/foxglove-layout.json");

/// The layout of a run of `scene`, as JSON text.
pub fn for_scene(scene: &Scene) -> String {
    let mut layout: Value = serde_json::from_str(SHIPPED).expect("the shipped layout is JSON");
    let paths: Vec<Value> = scene
        .planes
        .iter()
        .enumerate()
        .map(|(i, plane)| {
            let (value, label) = match literal(&plane.name) {
                Some(name) => (
                    format!("/weights.planes[:]{{plane=={name}}}.lambda"),
                    plane.name.clone(),
                ),
                None => (
                    format!("/weights.planes[{i}].lambda"),
                    format!("row {} of /weights", i + 1),
                ),
            };
            json!({
                "value": value,
                "enabled": true,
                "timestampMethod": "receiveTime",
                "label": label,
            })
        })
        .collect();
    let weights = &mut layout["configById"]["Plot!weights"];
    weights["paths"] = Value::Array(paths);
    // Foxglove reads a panel's title from `foxglovePanelTitle`, Lichtblick from
    // `lichtblickPanelTitle`: both are written.
    let title = json!(format!("Normalised weights lambda ({})", scene.name));
    weights["foxglovePanelTitle"] = title.clone();
    weights["lichtblickPanelTitle"] = title;
    let mut text = serde_json::to_string_pretty(&layout).expect("a JSON value");
    text.push('\n');
    text
}

/// A string literal of Foxglove's message paths for a plane's name: in double quotes, or in
/// single quotes when it holds a double quote; `None` for a name holding both, which no literal
/// spells (its series then reads the plane's row by its place, which is the plane's own only
/// while every plane before it is weighed).
fn literal(name: &str) -> Option<String> {
    if !name.contains('"') {
        Some(format!("\"{name}\""))
    } else if !name.contains('\'') {
        Some(format!("'{name}'"))
    } else {
        None
    }
}
