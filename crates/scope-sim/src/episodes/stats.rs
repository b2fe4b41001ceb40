//! Dataset statistics: what a GOAT-Bench / A-EQA directory holds, after the loaders' rules.
//!
//! [`dataset_stats`] accepts the directory layouts people actually point at: a dataset root with
//! `goatbench/` and `aeqa/` below it (ours, or `shared/data`), a `goatbench` directory holding
//! split directories, one split directory (`val_unseen/`, with `content/`), a directory of
//! content files, an `aeqa` directory, or a single content or question file. Every file is read
//! through the same loaders as an evaluation, so the numbers are what a run would see.

use super::EpisodeError;
use super::goat::GoalType;
use super::load::{LoadCounts, list_json, load_aeqa, load_goat_content, read_maybe_gz};
use scope_core::config::EpisodesConfig;
use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// What a dataset directory holds.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DatasetStats {
    /// The directory (or file) summarised.
    pub root: PathBuf,
    /// The word limit the description rule used.
    pub description_max_words: u32,
    /// GOAT-Bench content files read.
    pub goat_files: usize,
    /// Distinct GOAT scenes.
    pub goat_scenes: usize,
    /// GOAT episodes that survive the rules.
    pub episodes: usize,
    /// Counts per goal type before and after the rules, and what was dropped.
    pub goat: LoadCounts,
    /// A-EQA question files read.
    pub aeqa_files: usize,
    /// Distinct A-EQA scenes.
    pub aeqa_scenes: usize,
    /// A-EQA questions.
    pub questions: usize,
    /// A-EQA questions per category.
    pub questions_per_category: BTreeMap<String, usize>,
}

/// The dataset files found under a path.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DatasetFiles {
    /// GOAT-Bench content files.
    pub goat: Vec<PathBuf>,
    /// A-EQA question lists.
    pub aeqa: Vec<PathBuf>,
}

/// Finds the GOAT-Bench content files and A-EQA lists under `path` (see the module docs for the
/// layouts understood). A single file is classified by its first JSON character (`[` → A-EQA).
///
/// # Errors
/// [`EpisodeError::Io`] for unreadable paths, [`EpisodeError::Layout`] when nothing is found.
pub fn discover(path: &Path) -> Result<DatasetFiles, EpisodeError> {
    let mut files = DatasetFiles::default();
    if path.is_file() {
        let bytes = read_maybe_gz(path)?;
        let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
        if first == Some(&b'[') {
            files.aeqa.push(path.to_owned());
        } else {
            files.goat.push(path.to_owned());
        }
        return Ok(files);
    }
    if !path.is_dir() {
        return Err(EpisodeError::Io {
            path: path.display().to_string(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or directory"),
        });
    }
    let goat_root = path.join("goatbench");
    let aeqa_root = path.join("aeqa");
    if goat_root.is_dir() || aeqa_root.is_dir() {
        if goat_root.is_dir() {
            files.goat = goat_files_under(&goat_root)?;
        }
        if aeqa_root.is_dir() {
            files.aeqa = list_json(&aeqa_root)?;
        }
    } else {
        let named_aeqa = path.file_name().is_some_and(|n| n == "aeqa");
        if named_aeqa {
            files.aeqa = list_json(path)?;
        } else {
            files.goat = goat_files_under(path)?;
        }
    }
    if files.goat.is_empty() && files.aeqa.is_empty() {
        return Err(EpisodeError::Layout {
            path: path.display().to_string(),
            message: "no dataset found: expected goatbench/<split>/content/*.json.gz and/or \
                      aeqa/*.json, a split directory, or content files"
                .into(),
        });
    }
    Ok(files)
}

/// Content files of a `goatbench` root (split dirs), a split dir, or a dir of content files.
fn goat_files_under(dir: &Path) -> Result<Vec<PathBuf>, EpisodeError> {
    if dir.join("content").is_dir() {
        return list_json(&dir.join("content"));
    }
    let direct = list_json(dir)?;
    if !direct.is_empty() {
        return Ok(direct);
    }
    let mut out = Vec::new();
    let io = |source| EpisodeError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut splits: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("content").is_dir())
        .collect();
    splits.sort();
    for s in splits {
        out.extend(list_json(&s.join("content"))?);
    }
    Ok(out)
}

/// Summarises the dataset under `path` with the loaders' rules.
///
/// # Errors
/// As [`discover`], [`load_goat_content`] and [`load_aeqa`]: the first bad file stops it.
pub fn dataset_stats(path: &Path, cfg: &EpisodesConfig) -> Result<DatasetStats, EpisodeError> {
    let files = discover(path)?;
    let mut stats = DatasetStats {
        root: path.to_owned(),
        description_max_words: cfg.description_max_words,
        ..DatasetStats::default()
    };
    let mut scenes = BTreeSet::new();
    for f in &files.goat {
        let load = load_goat_content(f, cfg)?;
        stats.goat_files += 1;
        stats.episodes += load.episodes.len();
        stats.goat.add(&load.counts);
        scenes.extend(load.scenes);
    }
    stats.goat_scenes = scenes.len();
    let mut aeqa_scenes = BTreeSet::new();
    for f in &files.aeqa {
        let qs = load_aeqa(f)?;
        stats.aeqa_files += 1;
        stats.questions += qs.len();
        for q in qs {
            *stats.questions_per_category.entry(q.category).or_default() += 1;
            aeqa_scenes.insert(q.scene);
        }
    }
    stats.aeqa_scenes = aeqa_scenes.len();
    Ok(stats)
}

impl fmt::Display for DatasetStats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "dataset {}", self.root.display())?;
        if self.goat_files > 0 {
            let g = &self.goat;
            writeln!(
                f,
                "GOAT-Bench: {} content file(s), {} scene(s)",
                self.goat_files, self.goat_scenes
            )?;
            writeln!(
                f,
                "  episodes          {:>7}   ({} in files, {} dropped with no subtask left)",
                self.episodes, g.episodes_in_files, g.episodes_dropped
            )?;
            writeln!(f, "  {:<16} {:>8} {:>8}", "goal type", "in files", "loaded")?;
            for t in GoalType::ALL {
                let a = g.subtasks_in_files.get(&t).copied().unwrap_or(0);
                let b = g.subtasks_loaded.get(&t).copied().unwrap_or(0);
                writeln!(f, "  {:<16} {a:>8} {b:>8}", t.as_str())?;
            }
            writeln!(
                f,
                "  {:<16} {:>8} {:>8}",
                "total",
                g.total_in_files(),
                g.total_loaded()
            )?;
            writeln!(
                f,
                "  descriptions dropped: {} longer than {} words, {} without lang_desc",
                g.descriptions_dropped, self.description_max_words, g.descriptions_missing
            )?;
        }
        if self.aeqa_files > 0 {
            writeln!(
                f,
                "A-EQA: {} file(s), {} question(s), {} scene(s)",
                self.aeqa_files, self.questions, self.aeqa_scenes
            )?;
            writeln!(f, "  {:<28} {:>9}", "category", "questions")?;
            for (c, n) in &self.questions_per_category {
                writeln!(f, "  {c:<28} {n:>9}")?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::episodes::fixture::{self, write_fixture};
    #[cfg(feature = "real-data")]
    use crate::episodes::real_data;
    use std::path::Path;

    /// What `dataset_stats` must find under a data root.
    struct Want {
        files: usize,
        episodes: usize,
        object: usize,
        description: usize,
        image: usize,
        questions: usize,
        aeqa_file: &'static str,
        one_goat_file: &'static str,
        episodes_in_that_file: usize,
    }

    /// The same numbers from every entry point: the root, `goatbench`, the split, `content`,
    /// `aeqa`, the question file, one content file.
    fn check_stats(root: &Path, want: &Want) {
        let cfg = EpisodesConfig::default();
        let total = want.object + want.description + want.image;
        let s = dataset_stats(root, &cfg).unwrap();
        assert_eq!(
            (s.goat_files, s.goat_scenes, s.episodes),
            (want.files, want.files, want.episodes)
        );
        assert_eq!(s.goat.total_in_files(), total);
        assert_eq!(s.goat.subtasks_in_files[&GoalType::Object], want.object);
        assert_eq!(
            s.goat.subtasks_in_files[&GoalType::Description],
            want.description
        );
        assert_eq!(s.goat.subtasks_in_files[&GoalType::Image], want.image);
        assert_eq!(s.goat.descriptions_dropped, 0);
        assert_eq!(s.questions, want.questions);
        assert_eq!(s.questions_per_category.len(), 7);
        let text = s.to_string();
        let object_row = format!("  {:<16} {:>8} {:>8}", "object", want.object, want.object);
        assert!(text.contains(&object_row), "{object_row:?} in\n{text}");
        let total_row = format!("  {:<16} {:>8} {:>8}", "total", total, total);
        assert!(text.contains(&total_row), "{total_row:?} in\n{text}");
        assert!(text.contains("world knowledge"), "{text}");
        for p in [
            root.join("goatbench"),
            root.join("goatbench/val_unseen"),
            root.join("goatbench/val_unseen/content"),
        ] {
            let g = dataset_stats(&p, &cfg).unwrap();
            assert_eq!(
                (g.episodes, g.goat.total_in_files(), g.questions),
                (want.episodes, total, 0)
            );
        }
        let a = dataset_stats(&root.join("aeqa"), &cfg).unwrap();
        assert_eq!((a.questions, a.goat_files), (want.questions, 0));
        let f = dataset_stats(&root.join(want.aeqa_file), &cfg).unwrap();
        assert_eq!(f.questions, want.questions);
        let one = dataset_stats(&root.join(want.one_goat_file), &cfg).unwrap();
        assert_eq!(one.episodes, want.episodes_in_that_file);
    }

    #[test]
    fn stats_of_the_fixture_from_every_entry_point() {
        let d = tempfile::tempdir().unwrap();
        let f = write_fixture(d.path()).unwrap();
        check_stats(
            &f.root,
            &Want {
                files: 2,
                episodes: fixture::FIXTURE_EPISODES,
                object: fixture::FIXTURE_OBJECT_SUBTASKS,
                description: fixture::FIXTURE_DESCRIPTION_SUBTASKS,
                image: fixture::FIXTURE_IMAGE_SUBTASKS,
                questions: fixture::FIXTURE_QUESTIONS,
                aeqa_file: fixture::FIXTURE_AEQA_FILE,
                one_goat_file: fixture::FIXTURE_GOAT_FILES[1],
                episodes_in_that_file: 2,
            },
        );
        let s = dataset_stats(&f.root, &EpisodesConfig::default()).unwrap();
        assert_eq!(s.questions_per_category["object localization"], 2);
    }

    #[test]
    #[cfg(feature = "real-data")]
    fn real_data_stats_from_every_entry_point() {
        let root = real_data();
        check_stats(
            &root,
            &Want {
                files: 3,
                episodes: 30,
                object: 85,
                description: 79,
                image: 58,
                questions: 184,
                aeqa_file: fixture::REAL_AEQA_FILE,
                one_goat_file: fixture::REAL_GOAT_FILES[2],
                episodes_in_that_file: 10,
            },
        );
        let s = dataset_stats(&root, &EpisodesConfig::default()).unwrap();
        assert_eq!(s.questions_per_category["object localization"], 35);
    }

    /// Dropped descriptions plus loaded ones are the descriptions in the files.
    fn check_word_limit(root: &Path, descriptions: usize, words: u32) {
        let cfg = EpisodesConfig {
            description_max_words: words,
            ..EpisodesConfig::default()
        };
        let s = dataset_stats(&root.join("goatbench"), &cfg).unwrap();
        assert!(s.goat.descriptions_dropped > 0);
        assert_eq!(
            s.goat.subtasks_loaded[&GoalType::Description] + s.goat.descriptions_dropped,
            descriptions
        );
    }

    #[test]
    fn a_tighter_word_limit_drops_fixture_descriptions() {
        let d = tempfile::tempdir().unwrap();
        let f = write_fixture(d.path()).unwrap();
        check_word_limit(&f.root, fixture::FIXTURE_DESCRIPTION_SUBTASKS, 14);
    }

    #[test]
    #[cfg(feature = "real-data")]
    fn real_data_a_tighter_word_limit_drops_descriptions() {
        check_word_limit(&real_data(), 79, 20);
    }

    #[test]
    fn empty_and_missing_directories_are_named() {
        let cfg = EpisodesConfig::default();
        let d = tempfile::tempdir().unwrap();
        let e = dataset_stats(d.path(), &cfg).unwrap_err();
        assert!(matches!(e, EpisodeError::Layout { .. }), "{e}");
        let e = dataset_stats(&d.path().join("missing"), &cfg)
            .unwrap_err()
            .to_string();
        assert!(e.contains("missing"), "{e}");
    }
}
