//! Test fixtures shared by the machines' unit tests: reference images and a step's inputs.

use crate::policy::{FrontierInput, MemoryObjectView, MemorySnapshot};
use crate::step::StepInput;
use scope_core::InstanceId;
use scope_map::FrontierId;
use scope_vlm::{Image, ImageId};
use std::sync::Arc;

/// A reference image (no pixels) with id `id`.
pub(crate) fn img(id: u64) -> Arc<Image> {
    Arc::new(Image::reference(ImageId(id)))
}

/// A step's inputs: the agent at the origin facing −z, one snapshot (image 10) showing a bed
/// (instance 7, crop 11) and a lamp (instance 8, no crop), and `n_frontiers` frontiers 4 m apart
/// along x at z = −2 m, with snapshot images 100 + i when `images`.
pub(crate) fn step_input(n_frontiers: u32, images: bool) -> StepInput {
    StepInput {
        agent_xz: [0.0, 0.0],
        agent_yaw_rad: 0.0,
        forward: Some(img(1)),
        snapshots: vec![MemorySnapshot {
            view_point_xz: [0.0, 0.0],
            image: img(10),
            objects: vec![
                MemoryObjectView {
                    instance: InstanceId(7),
                    class: "bed".into(),
                    crop: Some(img(11)),
                },
                MemoryObjectView {
                    instance: InstanceId(8),
                    class: "lamp".into(),
                    crop: None,
                },
            ],
        }],
        frontiers: (0..n_frontiers)
            .map(|i| FrontierInput {
                id: FrontierId(i),
                position_xz: [i as f32 * 4.0 + 2.0, -2.0],
                image: images.then(|| img(100 + u64::from(i))),
                detected: Vec::new(),
            })
            .collect(),
    }
}
