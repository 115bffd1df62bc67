//! `foxglove-layout.json` of a run folder: the shipped layout (`configs/foxglove-layout.json`)
//! with the weights plot made for the run's scene, one series a plane, picked from `/weights` by
//! its name (a message-path filter, `/weights.planes[:]{plane=="wall"}.lambda`), so that each
//! series follows its plane whatever the planes weighed at a step; with the filtered estimator,
//! a plot of its pose's errors against the truth beside the sizes its covariance expects
//! (`/filter/pose`), next to the image error's.

use crate::scene::Scene;
use crate::vision::EstimatorKind;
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
    if scene.vision().estimator == EstimatorKind::Filtered {
        add_filter_plot(&mut layout);
    }
    let mut text = serde_json::to_string_pretty(&layout).expect("a JSON value");
    text.push('\n');
    text
}

/// The filtered estimator's plot, `Plot!filter`, beside `Plot!image`: the translation (mm) and
/// rotation (deg) errors of its pose against the truth, each with the size its covariance
/// expects of it.
fn add_filter_plot(layout: &mut Value) {
    let series = |field: &str, label: &str| {
        json!({
            "value": format!("/filter/pose.{field}"),
            "enabled": true,
            "timestampMethod": "receiveTime",
            "label": label,
        })
    };
    let mut plot = layout["configById"]["Plot!translation"].clone();
    plot["paths"] = json!([
        series("error_translation_mm", "translation error (mm)"),
        series("expected_translation_mm", "expected (mm)"),
        series("error_rotation_deg", "rotation error (deg)"),
        series("expected_rotation_deg", "expected (deg)"),
    ]);
    let title = json!("Filtered pose: error and expected size");
    plot["foxglovePanelTitle"] = title.clone();
    plot["lichtblickPanelTitle"] = title;
    layout["configById"]["Plot!filter"] = plot;
    if let Some(cell) = find_leaf(&mut layout["layout"], "Plot!image") {
        *cell = json!({
            "first": "Plot!image",
            "second": "Plot!filter",
            "direction": "row",
            "splitPercentage": 50,
        });
    }
}

/// The leaf of a layout tree that names `panel`.
fn find_leaf<'a>(node: &'a mut Value, panel: &str) -> Option<&'a mut Value> {
    fn holds(node: &Value, panel: &str) -> bool {
        node.as_str() == Some(panel)
            || ["first", "second"]
                .iter()
                .any(|key| node.get(key).is_some_and(|child| holds(child, panel)))
    }
    if node.as_str() == Some(panel) {
        return Some(node);
    }
    let key = ["first", "second"]
        .into_iter()
        .find(|key| node.get(key).is_some_and(|child| holds(child, panel)))?;
    find_leaf(node.get_mut(key)?, panel)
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
