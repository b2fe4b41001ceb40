//! GOAT-Bench content and A-EQA lists.

use super::*;

// ---------------------------------------------------------------------------------------------
// GOAT-Bench content and A-EQA lists

/// The fixture's GOAT content documents (plain and gunzipped) and its A-EQA list, as JSON.
struct Datasets {
    goat: Vec<Value>,
    aeqa: Value,
}

fn datasets(dir: &Path) -> Datasets {
    write_fixture(dir).unwrap();
    let goat = FIXTURE_GOAT_FILES
        .iter()
        .map(|f| serde_json::from_slice(&read_maybe_gz(&dir.join(f)).unwrap()).unwrap())
        .collect();
    let aeqa =
        serde_json::from_slice(&read_maybe_gz(&dir.join(FIXTURE_AEQA_FILE)).unwrap()).unwrap();
    Datasets { goat, aeqa }
}

/// How the bytes reach the loader.
#[derive(Clone, Copy, Debug)]
enum Wrapping {
    /// A `.json` file.
    Plain,
    /// A `.json.gz` file holding the gzip of the bytes.
    Gzip,
    /// A `.json.gz` file holding the gzip of the bytes, cut short (by the per-mille given).
    CutGzip(u16),
    /// A `.json` file whose bytes start with the gzip magic.
    Magic,
}

fn wrapping() -> impl Strategy<Value = Wrapping> {
    prop_oneof![
        4 => Just(Wrapping::Plain),
        2 => Just(Wrapping::Gzip),
        1 => (0u16..1000).prop_map(Wrapping::CutGzip),
        1 => Just(Wrapping::Magic),
    ]
}

/// Writes `bytes` the way `w` says; returns the file.
fn write_wrapped(dir: &Path, stem: &str, bytes: &[u8], w: Wrapping) -> PathBuf {
    let (name, data) = match w {
        Wrapping::Plain => (format!("{stem}.json"), bytes.to_vec()),
        Wrapping::Gzip => (format!("{stem}.json.gz"), gzip(bytes)),
        Wrapping::CutGzip(per_mille) => {
            let mut g = gzip(bytes);
            g.truncate(g.len() * usize::from(per_mille) / 1000);
            (format!("{stem}.json.gz"), g)
        }
        Wrapping::Magic => {
            let mut g = vec![0x1f, 0x8b];
            g.extend_from_slice(bytes);
            (format!("{stem}.json"), g)
        }
    };
    let path = dir.join(name);
    write_fresh(&path, &data);
    path
}

/// The GOAT loader on one file, through the file and through `parse_json` + `normalise_goat`.
fn check_goat(path: &Path, bytes: &[u8], plain: bool, tally: &Tally) -> TestCaseResult {
    let cfg = EpisodesConfig::default();
    let origin = path.display().to_string();
    let r = load_goat_content(path, &cfg);
    tally.count("load_goat_content", &r);
    match &r {
        Ok(load) => {
            for ep in &load.episodes {
                prop_assert!(
                    !ep.subtasks.is_empty(),
                    "episode {} kept without subtasks",
                    ep.id
                );
                prop_assert!(ep.start.position.iter().all(|c| c.is_finite()));
                prop_assert!(ep.start.yaw_rad.is_finite());
                for s in &ep.subtasks {
                    prop_assert!(
                        !s.goals.is_empty(),
                        "subtask {} without goals",
                        s.task_index
                    );
                }
            }
        }
        Err(e) => check_episode_error(e, &origin)?,
    }
    if plain {
        // The same bytes in memory, named by a made-up origin.
        let origin = "<fuzz goat>";
        let parsed = parse_json::<GoatContentFile>(bytes, origin)
            .and_then(|f| normalise_goat(&f, origin, &cfg));
        prop_assert_eq!(parsed.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &parsed {
            check_episode_error(e, origin)?;
        }
    }
    Ok(())
}

fn check_aeqa(path: &Path, bytes: &[u8], plain: bool, tally: &Tally) -> TestCaseResult {
    let origin = path.display().to_string();
    let r = load_aeqa(path);
    tally.count("load_aeqa", &r);
    match &r {
        Ok(qs) => {
            for q in qs {
                prop_assert!(q.start.position.iter().all(|c| c.is_finite()));
                prop_assert!(!q.scene.0.is_empty());
            }
        }
        Err(e) => check_episode_error(e, &origin)?,
    }
    if plain {
        let origin = "<fuzz aeqa>";
        let parsed = parse_json::<Vec<AeqaQuestionRecord>>(bytes, origin)
            .and_then(|r| normalise_aeqa(&r, origin));
        prop_assert_eq!(parsed.is_ok(), r.is_ok(), "file and memory disagree");
        if let Err(e) = &parsed {
            check_episode_error(e, origin)?;
        }
    }
    Ok(())
}

#[test]
fn episode_loaders_take_arbitrary_bytes() {
    let dir = scratch("episodes-bytes");
    fuzz(
        "episode loaders/arbitrary bytes",
        8000,
        (proptest::collection::vec(any::<u8>(), 0..1024), wrapping()),
        |(bytes, w), tally| {
            let plain = matches!(w, Wrapping::Plain);
            check_goat(
                &write_wrapped(&dir, "content", &bytes, w),
                &bytes,
                plain,
                tally,
            )?;
            check_aeqa(
                &write_wrapped(&dir, "questions", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

#[test]
fn goat_loader_takes_near_miss_content_files() {
    let dir = scratch("goat-near-miss");
    let data = datasets(&dir.join("fixture"));
    fuzz(
        "GOAT content/near-miss files",
        8000,
        (
            any::<usize>(),
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
            wrapping(),
        ),
        |(which, edits, byte_edits, w), tally| {
            let bytes = near_miss_json(&data.goat[which % data.goat.len()], &edits, &byte_edits);
            let plain = matches!(w, Wrapping::Plain);
            check_goat(
                &write_wrapped(&dir, "content", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

#[test]
fn aeqa_loader_takes_near_miss_question_lists() {
    let dir = scratch("aeqa-near-miss");
    let data = datasets(&dir.join("fixture"));
    fuzz(
        "A-EQA list/near-miss files",
        8000,
        (
            proptest::collection::vec(json_edit(), 1..4),
            proptest::collection::vec(byte_edit(), 0..2),
            wrapping(),
        ),
        |(edits, byte_edits, w), tally| {
            let bytes = near_miss_json(&data.aeqa, &edits, &byte_edits);
            let plain = matches!(w, Wrapping::Plain);
            check_aeqa(
                &write_wrapped(&dir, "questions", &bytes, w),
                &bytes,
                plain,
                tally,
            )
        },
    );
}

/// The unedited fixture loads, so the near-misses start from valid files.
#[test]
fn the_fixture_documents_load_as_they_are() {
    let dir = scratch("fixture-as-is");
    let data = datasets(&dir.join("fixture"));
    let cfg = EpisodesConfig::default();
    for g in &data.goat {
        let f: GoatContentFile = parse_json(g.to_string().as_bytes(), "<fixture>").unwrap();
        assert!(
            !normalise_goat(&f, "<fixture>", &cfg)
                .unwrap()
                .episodes
                .is_empty()
        );
    }
    let r: Vec<AeqaQuestionRecord> =
        parse_json(data.aeqa.to_string().as_bytes(), "<fixture>").unwrap();
    assert!(!normalise_aeqa(&r, "<fixture>").unwrap().is_empty());
}
