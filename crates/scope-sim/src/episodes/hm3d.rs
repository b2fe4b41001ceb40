//! Where a benchmark scene's files live in an HM3D v0.2 tree, resolved as the reference does.
//!
//! HM3D keeps each scan in `<split>/<NNNNN>-<ID>/`, with `ID.basis.glb` (the mesh),
//! `ID.basis.navmesh` (the Recast navmesh), `ID.semantic.glb` and `ID.semantic.txt` (the
//! semantic annotations). The split is not read from the episode: as the SCOPE / 3D-Mem loaders
//! do, scans numbered below 800 are in `train` and the rest in `val`. GOAT-Bench names its scene
//! by mesh path (`hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb`, the last two components
//! are what count), A-EQA by folder (`episode_history = "00826-BFRyYbPCCPE"`).
//!
//! Generated houses take part too, so the Habitat path can be tested end to end: their folder is
//! `val/00900-<scene>` ([`Hm3dScene::generated`]), the path `scope episodes generate` writes
//! into GOAT files and A-EQA questions.

use std::path::{Path, PathBuf};

/// The scan number from which scans are in `val` (below it: `train`).
pub const FIRST_VAL_SCAN: u32 = 800;

/// The scan number every generated house is filed under.
pub const GENERATED_SCAN: u32 = 900;

/// One scan of an HM3D tree: its number and id, e.g. `00800` and `TEEsavR23oF`.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct Hm3dScene {
    /// The scan number (`800` for `00800-TEEsavR23oF`).
    pub number: u32,
    /// The scan id (`TEEsavR23oF`), the stem of its files.
    pub id: String,
}

/// The files of one scan under an HM3D root.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Hm3dFiles {
    /// The scan's folder, `<root>/<split>/NNNNN-ID`.
    pub dir: PathBuf,
    /// `ID.basis.glb`.
    pub mesh: PathBuf,
    /// `ID.basis.navmesh`.
    pub navmesh: PathBuf,
    /// `ID.semantic.glb`.
    pub semantic_mesh: PathBuf,
    /// `ID.semantic.txt`.
    pub semantic_txt: PathBuf,
}

impl Hm3dScene {
    /// The scan of a folder name `NNNNN-ID`; `None` when it has no numeric prefix or no id.
    pub fn from_folder(folder: &str) -> Option<Self> {
        let (number, id) = folder.split_once('-')?;
        if number.is_empty() || !number.bytes().all(|b| b.is_ascii_digit()) || id.is_empty() {
            return None;
        }
        Some(Self {
            number: number.parse().ok()?,
            id: id.to_owned(),
        })
    }

    /// The scan of a GOAT-Bench `scene_id` mesh path (`…/NNNNN-ID/ID.basis.glb`): the folder
    /// before the file. `None` when the path has no such folder or the file is not the
    /// folder's scan.
    pub fn from_mesh_path(scene_path: &str) -> Option<Self> {
        let mut parts = scene_path.rsplit(['/', '\\']).filter(|p| !p.is_empty());
        let file = parts.next()?;
        let scene = Self::from_folder(parts.next()?)?;
        let stem = file
            .strip_suffix(".basis.glb")
            .or_else(|| file.strip_suffix(".glb"))?;
        (stem == scene.id).then_some(scene)
    }

    /// The folder a generated house named `scene` is filed under (`00900-<scene>`).
    pub fn generated(scene: &str) -> Self {
        Self {
            number: GENERATED_SCAN,
            id: scene.to_owned(),
        }
    }

    /// `train` below scan [`FIRST_VAL_SCAN`], else `val`.
    pub fn split(&self) -> &'static str {
        if self.number < FIRST_VAL_SCAN {
            "train"
        } else {
            "val"
        }
    }

    /// The folder name, `NNNNN-ID`.
    pub fn folder(&self) -> String {
        format!("{:05}-{}", self.number, self.id)
    }

    /// The scan's folder under `root` (the folder holding `train/` and `val/`).
    pub fn dir(&self, root: &Path) -> PathBuf {
        root.join(self.split()).join(self.folder())
    }

    /// The scan's files under `root`.
    pub fn files(&self, root: &Path) -> Hm3dFiles {
        let dir = self.dir(root);
        let id = &self.id;
        Hm3dFiles {
            mesh: dir.join(format!("{id}.basis.glb")),
            navmesh: dir.join(format!("{id}.basis.navmesh")),
            semantic_mesh: dir.join(format!("{id}.semantic.glb")),
            semantic_txt: dir.join(format!("{id}.semantic.txt")),
            dir,
        }
    }

    /// The GOAT-Bench `scene_id` of this scan, as the benchmark's files write it
    /// (`hm3d/<split>//NNNNN-ID/ID.basis.glb`, double slash included).
    pub fn goat_scene_path(&self) -> String {
        format!(
            "hm3d/{}//{}/{}.basis.glb",
            self.split(),
            self.folder(),
            self.id
        )
    }
}

impl Hm3dFiles {
    /// The files of the list that do not exist, in the list's order (mesh, navmesh, then the
    /// semantic pair when `semantic`).
    pub fn missing(&self, semantic: bool) -> Vec<&Path> {
        let mut all = vec![self.mesh.as_path(), self.navmesh.as_path()];
        if semantic {
            all.push(&self.semantic_mesh);
            all.push(&self.semantic_txt);
        }
        all.into_iter().filter(|p| !p.is_file()).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn goat_paths_resolve_by_scan_number() {
        let s = Hm3dScene::from_mesh_path("hm3d/val//00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
            .expect("a scan");
        assert_eq!(
            (s.number, s.id.as_str(), s.split()),
            (800, "TEEsavR23oF", "val")
        );
        let f = s.files(Path::new("/d/hm3d"));
        assert_eq!(
            f.mesh,
            Path::new("/d/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.glb")
        );
        assert_eq!(
            f.navmesh,
            Path::new("/d/hm3d/val/00800-TEEsavR23oF/TEEsavR23oF.basis.navmesh")
        );
        // The split comes from the number, not from the path.
        let t = Hm3dScene::from_mesh_path("hm3d/val//00799-abc/abc.basis.glb").expect("a scan");
        assert_eq!(t.split(), "train");
    }

    #[test]
    fn aeqa_folders_resolve_and_bad_names_do_not() {
        let s = Hm3dScene::from_folder("00826-BFRyYbPCCPE").expect("a scan");
        assert_eq!(s.dir(Path::new("r")), Path::new("r/val/00826-BFRyYbPCCPE"));
        assert_eq!(Hm3dScene::from_folder("gen-7"), None);
        assert_eq!(Hm3dScene::from_folder("00826-"), None);
        assert_eq!(Hm3dScene::from_mesh_path("gen/gen-7/gen-7.basis.glb"), None);
        assert_eq!(
            Hm3dScene::from_mesh_path("hm3d/val//00800-A/B.basis.glb"),
            None
        );
    }

    #[test]
    fn generated_houses_are_filed_under_val() {
        let s = Hm3dScene::generated("gen-7");
        assert_eq!(s.folder(), "00900-gen-7");
        assert_eq!(s.goat_scene_path(), "hm3d/val//00900-gen-7/gen-7.basis.glb");
        assert_eq!(
            Hm3dScene::from_mesh_path(&s.goat_scene_path()),
            Some(s.clone())
        );
        assert_eq!(Hm3dScene::from_folder(&s.folder()), Some(s));
    }

    proptest! {
        #[test]
        fn a_scan_round_trips_through_its_names(number in 0u32..100_000, id in "[A-Za-z0-9][A-Za-z0-9_-]{0,15}") {
            let s = Hm3dScene { number, id };
            prop_assert_eq!(Hm3dScene::from_folder(&s.folder()), Some(s.clone()));
            prop_assert_eq!(Hm3dScene::from_mesh_path(&s.goat_scene_path()), Some(s.clone()));
            prop_assert_eq!(s.split() == "val", number >= FIRST_VAL_SCAN);
        }
    }
}
