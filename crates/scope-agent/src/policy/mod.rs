//! The decision policy's pieces (METHOD.md §8): the step's inputs, the class prefilter,
//! decision prompt assembly and the text description of a frontier (the `scope-no-fimg`
//! ablation), and the [`Policy`] state machine that drives them (`machine.rs`).
//!
//! Prompt order (the templates in `prompts/` enforce it): task and definitions, goal (text,
//! image), forward view, every snapshot (image, then each object's class and crop), every
//! frontier (image or text, and its value with two decimals), the answer format with a
//! confidence 0–100 (our documented addition; the reference asks none).

mod machine;

pub use machine::{Policy, PolicyNeed};

use scope_core::InstanceId;
use scope_core::config::PolicyConfig;
use scope_map::FrontierId;
use scope_vlm::prompt::{
    FrontierView, Goal, PrefilterPrompt, PromptError, PromptSet, SnapshotObject, SnapshotView,
};
use scope_vlm::{Image, Sampling, VlmRequest};
use std::collections::BTreeSet;
use std::sync::Arc;

/// One remembered object of a snapshot.
#[derive(Clone, Debug)]
pub struct MemoryObjectView {
    /// The object's instance (the navigation target when chosen).
    pub instance: InstanceId,
    /// Its class name.
    pub class: String,
    /// Its crop, if any.
    pub crop: Option<Arc<Image>>,
}

/// One memory snapshot as the policy sees it.
#[derive(Clone, Debug)]
pub struct MemorySnapshot {
    /// The snapshot image (VLM resolution).
    pub image: Arc<Image>,
    /// The floor point `(x, z)` its frame was taken from (metres, habitat frame): where an
    /// A-EQA agent walks to before answering from it.
    pub view_point_xz: [f32; 2],
    /// Its objects.
    pub objects: Vec<MemoryObjectView>,
}

/// One frontier as the policy sees it.
#[derive(Clone, Debug)]
pub struct FrontierInput {
    /// Stable id.
    pub id: FrontierId,
    /// Floor position `(x, z)` of the frontier: its navigation point, where the graph is keyed
    /// (METHOD.md §14; metres, habitat frame).
    pub position_xz: [f32; 2],
    /// Its snapshot image, once rendered.
    pub image: Option<Arc<Image>>,
    /// What the agent's own detector found in that image (with the detector's misses and
    /// confusions), largest first: the only source of the text description of `scope-no-fimg`.
    pub detected: Vec<DetectedClass>,
}

/// One class the agent's detector found in a frontier's snapshot.
#[derive(Clone, Debug, PartialEq)]
pub struct DetectedClass {
    /// The detected class name (possibly confused with a similar one).
    pub class: String,
    /// Fraction of the image its mask covers, in [0, 1].
    pub pixel_share: f32,
}

/// Every distinct object class of the snapshots, sorted.
pub fn seen_classes(snapshots: &[MemorySnapshot]) -> Vec<String> {
    snapshots
        .iter()
        .flat_map(|s| s.objects.iter().map(|o| o.class.clone()))
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect()
}

/// The prefilter request over the seen classes.
///
/// # Errors
/// [`PromptError`] when the template fails to render.
pub fn prefilter_request(
    prompts: &PromptSet,
    goal: &Goal,
    classes: &[String],
    top_k: u32,
    sampling: Sampling,
) -> Result<VlmRequest, PromptError> {
    prompts.request(
        &PrefilterPrompt {
            goal: goal.clone(),
            classes: classes.to_vec(),
            top_k,
        },
        sampling,
    )
}

/// A snapshot shown in the prompt: its index in the input and the objects listed (prompt order).
#[derive(Clone, Debug, PartialEq)]
pub struct ShownSnapshot {
    /// Index into the step's input snapshots.
    pub input_index: usize,
    /// The objects listed, as (instance, class), in prompt order (`Object j`).
    pub objects: Vec<(InstanceId, String)>,
}

/// Keeps only snapshots with an object of a kept class and, inside them, only those objects
/// (`kept = None`: everything).
pub fn filter_snapshots(
    snapshots: &[MemorySnapshot],
    kept: Option<&[String]>,
) -> Vec<ShownSnapshot> {
    snapshots
        .iter()
        .enumerate()
        .filter_map(|(i, s)| {
            let objects: Vec<(InstanceId, String)> = s
                .objects
                .iter()
                .filter(|o| kept.is_none_or(|k| k.contains(&o.class)))
                .map(|o| (o.instance, o.class.clone()))
                .collect();
            (!objects.is_empty()).then_some(ShownSnapshot {
                input_index: i,
                objects,
            })
        })
        .collect()
}

/// The snapshot views of a decision prompt.
pub fn snapshot_views(snapshots: &[MemorySnapshot], shown: &[ShownSnapshot]) -> Vec<SnapshotView> {
    shown
        .iter()
        .filter_map(|s| {
            let snap = snapshots.get(s.input_index)?;
            Some(SnapshotView {
                image: snap.image.clone(),
                objects: s
                    .objects
                    .iter()
                    .filter_map(|(inst, _)| snap.objects.iter().find(|o| o.instance == *inst))
                    .map(|o| SnapshotObject {
                        category: o.class.clone(),
                        crop: o.crop.clone(),
                        instance: Some(o.instance),
                    })
                    .collect(),
            })
        })
        .collect()
}

/// A frontier in words: the classes the agent detected in its snapshot (never the renderer's
/// ground truth: the description goes to real models too), its distance and its direction
/// relative to the agent's heading (yaw 0 looks along −z, positive turns left).
pub fn describe_frontier(
    f: &FrontierInput,
    agent_xz: [f32; 2],
    agent_yaw_rad: f32,
    cfg: &PolicyConfig,
) -> String {
    let dx = f.position_xz[0] - agent_xz[0];
    let dz = f.position_xz[1] - agent_xz[1];
    let dist = (dx * dx + dz * dz).sqrt();
    let yaw = (-dx).atan2(-dz);
    let mut rel = (yaw - agent_yaw_rad).to_degrees() % 360.0;
    if rel > 180.0 {
        rel -= 360.0;
    } else if rel < -180.0 {
        rel += 360.0;
    }
    let dir = match rel {
        r if r.abs() <= 30.0 => "ahead",
        r if r.abs() >= 150.0 => "behind",
        r if r > 90.0 => "behind to the left",
        r if r > 0.0 => "to the left",
        r if r < -90.0 => "behind to the right",
        _ => "to the right",
    };
    let mut classes: Vec<(String, f32)> = Vec::new();
    for d in &f.detected {
        if d.pixel_share < cfg.frontier_text_min_share {
            continue;
        }
        let name = d.class.replace('_', " ");
        match classes.iter_mut().find(|(c, _)| *c == name) {
            Some((_, s)) => *s += d.pixel_share,
            None => classes.push((name, d.pixel_share)),
        }
    }
    classes.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    classes.truncate(cfg.frontier_text_max_classes as usize);
    let seen = if classes.is_empty() {
        "nothing recognisable".to_owned()
    } else {
        classes
            .iter()
            .map(|(c, _)| c.as_str())
            .collect::<Vec<_>>()
            .join(", ")
    };
    format!("an unexplored area {dist:.1} m away, {dir}; visible there: {seen}.")
}

/// A frontier view for the prompt: its image (or text) and the value shown, if any.
pub fn frontier_view(
    f: &FrontierInput,
    value: Option<f32>,
    agent_xz: [f32; 2],
    agent_yaw_rad: f32,
    cfg: &PolicyConfig,
) -> FrontierView {
    if cfg.frontier_images && f.image.is_some() {
        FrontierView {
            image: f.image.clone(),
            description: None,
            score: value,
        }
    } else {
        FrontierView {
            image: None,
            description: Some(describe_frontier(f, agent_xz, agent_yaw_rad, cfg)),
            score: value,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use scope_vlm::ImageId;
    use scope_vlm::request::VisibleInstance;

    fn obj(i: u32, c: &str) -> MemoryObjectView {
        MemoryObjectView {
            instance: InstanceId(i),
            class: c.into(),
            crop: None,
        }
    }

    #[test]
    fn prefilter_keeps_snapshots_and_objects_of_kept_classes() {
        let img = Arc::new(Image::reference(ImageId(1)));
        let snaps = vec![
            MemorySnapshot {
                view_point_xz: [0.0, 0.0],
                image: img.clone(),
                objects: vec![obj(1, "bed"), obj(2, "lamp")],
            },
            MemorySnapshot {
                view_point_xz: [0.0, 0.0],
                image: img.clone(),
                objects: vec![obj(3, "sink")],
            },
        ];
        assert_eq!(seen_classes(&snaps), vec!["bed", "lamp", "sink"]);
        let kept = vec!["bed".to_owned()];
        let shown = filter_snapshots(&snaps, Some(&kept));
        assert_eq!(
            shown,
            vec![ShownSnapshot {
                input_index: 0,
                objects: vec![(InstanceId(1), "bed".into())]
            }]
        );
        assert_eq!(filter_snapshots(&snaps, None).len(), 2);
        let views = snapshot_views(&snaps, &shown);
        assert_eq!(views[0].objects.len(), 1);
    }

    #[test]
    fn text_description_names_detected_classes_distance_direction() {
        // The image's grounding (the renderer's truth) says kitchen counter; the agent's
        // detector saw a counter and a tiny cup. Only the detections reach the text.
        let img = Image::reference(ImageId(2)).with_grounding(
            vec![VisibleInstance {
                id: InstanceId(2),
                category: "kitchen_counter".into(),
                pixel_share: 0.2,
            }],
            None,
        );
        let detected = vec![
            DetectedClass {
                class: "counter".into(),
                pixel_share: 0.2,
            },
            DetectedClass {
                class: "cup".into(),
                pixel_share: 0.001,
            },
        ];
        // Agent at the origin facing −z; frontier 2 m along −x: to the left.
        let f = FrontierInput {
            id: FrontierId(0),
            position_xz: [-2.0, 0.0],
            image: Some(Arc::new(img)),
            detected,
        };
        let cfg = PolicyConfig {
            frontier_images: false,
            ..PolicyConfig::default()
        };
        let d = describe_frontier(&f, [0.0, 0.0], 0.0, &cfg);
        assert_eq!(
            d,
            "an unexplored area 2.0 m away, to the left; visible there: counter."
        );
        // Without detections nothing is named, whatever the image shows.
        let blind = FrontierInput {
            detected: Vec::new(),
            ..f.clone()
        };
        assert!(describe_frontier(&blind, [0.0, 0.0], 0.0, &cfg).contains("nothing recognisable"));
        let v = frontier_view(&f, Some(3.5), [0.0, 0.0], 0.0, &cfg);
        assert!(v.image.is_none() && v.description.is_some());
        let ahead = FrontierInput {
            position_xz: [0.0, -3.0],
            ..f.clone()
        };
        assert!(describe_frontier(&ahead, [0.0, 0.0], 0.0, &cfg).contains("ahead"));
        let with_img = frontier_view(&f, None, [0.0, 0.0], 0.0, &PolicyConfig::default());
        assert!(with_img.image.is_some());
    }
}
