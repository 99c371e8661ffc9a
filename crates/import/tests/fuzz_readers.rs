//! Structure-aware fuzzing of the importers: each case copies one committed fixture (the ROS 1
//! bag, the MCAP file, the TUM folder or the plain frame folder) into a temporary folder and
//! damages the copy: bytes flipped, a little-endian length or offset overwritten with a
//! hostile value, bytes inserted (raw or hostile text lines), the file cut, or, in a folder, a
//! file removed. Listing and importing must answer with a value or an error, never a panic or
//! an abort; an import that fails must leave nothing at its out path, and one that succeeds
//! must have written an episode that opens with the frames it reports.
//!
//! The normal test run tries 64 cases; `DREAMITATE_FUZZ_CASES=10000` makes the long run (see
//! `bench/fuzz.sh`).

use dreamitate_core::Episode;
use dreamitate_import::{Format, ImportOptions, import, list};
use proptest::prelude::*;
use std::path::{Path, PathBuf};

fn cases() -> u32 {
    std::env::var("DREAMITATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// The fixtures fuzzed, one of each format.
const ROSBAG: &str = "camera.bag";
const MCAP: &str = "camera.mcap";
const TUM: &str = "tum";
/// A plain frame folder, which needs a frame rate.
const PLAIN: &str = "plain";

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn copy_into(from: &Path, to: &Path) {
    if from.is_dir() {
        std::fs::create_dir_all(to).unwrap();
        for e in std::fs::read_dir(from).unwrap() {
            let e = e.unwrap();
            copy_into(&e.path(), &to.join(e.file_name()));
        }
    } else {
        std::fs::copy(from, to).unwrap();
    }
}

/// Every file at or below `path`, sorted.
fn files(path: &Path) -> Vec<PathBuf> {
    if !path.is_dir() {
        return vec![path.to_owned()];
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(path).unwrap() {
        out.extend(files(&e.unwrap().path()));
    }
    out.sort();
    out
}

/// One damage to one file of the copied recording.
#[derive(Debug, Clone)]
enum Damage {
    Flip {
        at: usize,
        mask: u8,
    },
    /// A little-endian `u32` written over 4 bytes: record lengths, counts and offsets.
    Word {
        at: usize,
        value: u32,
    },
    Insert {
        at: usize,
        bytes: Vec<u8>,
    },
    Cut(usize),
    /// In a folder, the file is removed (a single-file recording is cut to nothing).
    Remove,
}

fn hostile_word() -> impl Strategy<Value = u32> {
    prop_oneof![
        Just(0),
        Just(1),
        Just(u32::MAX),
        Just(0x7fff_ffff),
        Just(0x8000_0000),
        Just(0xffff),
        any::<u32>(),
    ]
}

fn inserted() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(any::<u8>(), 1..16),
        prop_oneof![
            Just("nan rgb/nan.png\n"),
            Just("-1e308 depth/000000.png\n"),
            Just("1e308 ../../etc/passwd\n"),
            Just("0.0 /\n"),
            Just("1.0 1.0 1.0 1.0 nan 0 0 0\n"),
            Just("# comment\n\n\n"),
            Just("{\"fx\": -1, \"fy\": 0, \"cx\": 1e309}"),
            Just("\u{0}\u{0}\u{0}\u{0}"),
        ]
        .prop_map(|s| s.as_bytes().to_vec()),
    ]
}

fn damage() -> impl Strategy<Value = (usize, Damage)> {
    (
        any::<usize>(),
        prop_oneof![
            3 => (any::<usize>(), any::<u8>()).prop_map(|(at, mask)| Damage::Flip { at, mask }),
            3 => (any::<usize>(), hostile_word()).prop_map(|(at, value)| Damage::Word { at, value }),
            2 => (any::<usize>(), inserted()).prop_map(|(at, bytes)| Damage::Insert { at, bytes }),
            1 => any::<usize>().prop_map(Damage::Cut),
            1 => Just(Damage::Remove),
        ],
    )
}

fn apply(root: &Path, (which, d): &(usize, Damage)) {
    let all = files(root);
    if all.is_empty() {
        return;
    }
    let path = &all[which % all.len()];
    let mut bytes = std::fs::read(path).unwrap();
    let n = bytes.len();
    match d {
        Damage::Flip { at, mask } if n > 0 => bytes[at % n] ^= mask | 1,
        Damage::Word { at, value } if n >= 4 => {
            let i = at % (n - 3);
            bytes[i..i + 4].copy_from_slice(&value.to_le_bytes());
        }
        Damage::Insert { at, bytes: b } => {
            let i = at % (n + 1);
            bytes.splice(i..i, b.iter().copied());
        }
        Damage::Cut(at) => bytes.truncate(at % (n + 1)),
        Damage::Remove if root.is_dir() => {
            std::fs::remove_file(path).unwrap();
            return;
        }
        Damage::Remove => bytes.clear(),
        Damage::Flip { .. } | Damage::Word { .. } => {}
    }
    std::fs::write(path, bytes).unwrap();
}

/// Damages a copy of the fixture `name`, lists it and imports it.
fn fuzz_import(
    name: &str,
    damages: &[(usize, Damage)],
    fps: Option<f64>,
) -> Result<(), TestCaseError> {
    let plain = name == PLAIN;
    let tmp = tempfile::tempdir().unwrap();
    let input = tmp.path().join(name);
    copy_into(&fixture(name), &input);
    for d in damages {
        apply(&input, d);
    }
    let format = if plain { Format::Folder } else { Format::Auto };
    let _ = list(&input, format, &mut |_| {});
    let options = ImportOptions {
        format,
        // A plain folder has no timestamps; without a rate every import would stop there.
        fps: if plain {
            Some(fps.unwrap_or(10.0))
        } else {
            fps
        },
        task: "pour".into(),
        labels: vec!["cup".into()],
        ..ImportOptions::default()
    };
    let out = tmp.path().join("episode");
    match import(&input, &out, &options, &mut |_| {}) {
        Err(e) => prop_assert!(!out.exists(), "{e} but {} exists", out.display()),
        Ok(report) => {
            let ep = Episode::open(&out);
            prop_assert!(
                ep.is_ok(),
                "import wrote an episode that does not open: {:?}",
                ep.err()
            );
            prop_assert_eq!(ep.unwrap().num_frames(), report.frames);
        }
    }
    Ok(())
}

fn fps() -> impl Strategy<Value = Option<f64>> {
    prop::option::of(prop_oneof![Just(10.0), Just(3.0), Just(1000.0)])
}

// One test per format, so that a failure (or an abort, which ends the whole run) names it.
proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn rosbag_importer_never_panics(damages in prop::collection::vec(damage(), 1..4), fps in fps()) {
        fuzz_import(ROSBAG, &damages, fps)?;
    }

    #[test]
    fn mcap_importer_never_panics(damages in prop::collection::vec(damage(), 1..4), fps in fps()) {
        fuzz_import(MCAP, &damages, fps)?;
    }

    #[test]
    fn tum_importer_never_panics(damages in prop::collection::vec(damage(), 1..4), fps in fps()) {
        fuzz_import(TUM, &damages, fps)?;
    }

    #[test]
    fn plain_folder_importer_never_panics(damages in prop::collection::vec(damage(), 1..4), fps in fps()) {
        fuzz_import(PLAIN, &damages, fps)?;
    }
}

/// Each undamaged fixture imports, so the fuzz cases start from readable recordings and the
/// errors they meet come from the damage.
#[test]
fn every_fuzzed_fixture_imports_undamaged() {
    for name in [ROSBAG, MCAP, TUM, PLAIN] {
        let plain = name == PLAIN;
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("episode");
        let options = ImportOptions {
            format: if plain { Format::Folder } else { Format::Auto },
            fps: plain.then_some(10.0),
            ..ImportOptions::default()
        };
        let report = import(&fixture(name), &out, &options, &mut |_| {}).unwrap();
        assert!(report.frames > 0, "{name}");
    }
}
