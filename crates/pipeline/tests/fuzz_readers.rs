//! Structure-aware fuzzing of the task recipe reader. Each case starts from the text of a
//! built-in recipe (`recipes/*.toml`) and damages it: a line removed, a real key (of the
//! recipe, its black-out or its dream table, or an unknown one) inserted with a hostile value
//! of any type, an existing key's value replaced, bytes flipped or the text cut. `Recipe::load`
//! must answer with a recipe or an error, never a panic, and a recipe it accepts must pass its
//! own dream validation, since the pipeline dreams from it without checking again.
//!
//! The normal test run tries 64 cases; `DREAMITATE_FUZZ_CASES=10000` makes the long run (see
//! `bench/fuzz.sh`).

use dreamitate_dream::DreamConfig;
use dreamitate_pipeline::Recipe;
use proptest::prelude::*;
use std::path::PathBuf;
use std::sync::OnceLock;

fn cases() -> u32 {
    std::env::var("DREAMITATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// The built-in recipes' texts, read once.
fn builtins() -> &'static [String] {
    static B: OnceLock<Vec<String>> = OnceLock::new();
    B.get_or_init(|| {
        let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recipes");
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect();
        paths.sort();
        assert!(!paths.is_empty(), "no built-in recipes");
        paths
            .iter()
            .map(|p| std::fs::read_to_string(p).unwrap())
            .collect()
    })
}

/// Every key a recipe may hold (top level, `[blackout]`, `[dream]`) and one it may not.
fn key_names() -> &'static [String] {
    static K: OnceLock<Vec<String>> = OnceLock::new();
    K.get_or_init(|| {
        let dream = toml::Value::try_from(DreamConfig::default()).unwrap();
        let mut names: Vec<String> = dream.as_table().unwrap().keys().cloned().collect();
        names.extend(
            [
                "task",
                "demonstrator",
                "blackout",
                "dream",
                "count",
                "max_size",
                "bogus",
            ]
            .map(String::from),
        );
        names
    })
}

/// A TOML value of any type, in range or far out of it.
fn hostile_value() -> impl Strategy<Value = String> {
    prop_oneof![
        prop_oneof![
            Just("nan"),
            Just("inf"),
            Just("-inf"),
            Just("-1"),
            Just("0"),
            Just("1e39"),
            Just("-0.0"),
            Just("18446744073709551616"),
            Just("9223372036854775807"),
            Just("-9223372036854775808"),
            Just("true"),
            Just("\"robot\""),
            Just("\"hand\""),
            Just("\"block-on-block\""),
            Just("\"\""),
            Just("[]"),
            Just("[1.0]"),
            Just("[0.5, 0.2]"),
            Just("[-1e30, 1e30]"),
            Just("[1, 2, 3]"),
            Just("[\"red_cube\", \"red_cube\"]"),
            Just("{}"),
            Just("{ red_cube = 1000000000 }"),
            Just("1979-05-27T07:32:00Z"),
        ]
        .prop_map(String::from),
        any::<i64>().prop_map(|i| i.to_string()),
        any::<f64>().prop_map(|f| format!("{f:?}")),
        (any::<f32>(), any::<f32>()).prop_map(|(a, b)| format!("[{a:?}, {b:?}]")),
        "[a-z_]{0,8}".prop_map(|s| format!("{s:?}")),
    ]
}

/// One damage to a recipe's text.
#[derive(Debug, Clone)]
enum Damage {
    RemoveLine(usize),
    InsertKey {
        line: usize,
        key: usize,
        value: String,
    },
    ReplaceValue {
        line: usize,
        value: String,
    },
    FlipByte {
        at: usize,
        mask: u8,
    },
    Cut(usize),
}

fn damage() -> impl Strategy<Value = Damage> {
    prop_oneof![
        1 => any::<usize>().prop_map(Damage::RemoveLine),
        3 => (any::<usize>(), any::<usize>(), hostile_value())
            .prop_map(|(line, key, value)| Damage::InsertKey { line, key, value }),
        3 => (any::<usize>(), hostile_value())
            .prop_map(|(line, value)| Damage::ReplaceValue { line, value }),
        1 => (any::<usize>(), any::<u8>()).prop_map(|(at, mask)| Damage::FlipByte { at, mask }),
        1 => any::<usize>().prop_map(Damage::Cut),
    ]
}

fn apply(text: String, d: &Damage) -> Vec<u8> {
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    match d {
        Damage::RemoveLine(i) if !lines.is_empty() => {
            let n = lines.len();
            lines.remove(i % n);
        }
        Damage::InsertKey { line, key, value } => {
            let names = key_names();
            let at = line % (lines.len() + 1);
            lines.insert(at, format!("{} = {value}", names[key % names.len()]));
        }
        Damage::ReplaceValue { line, value } => {
            let assignments: Vec<usize> = (0..lines.len())
                .filter(|&i| lines[i].contains(" = "))
                .collect();
            if !assignments.is_empty() {
                let i = assignments[line % assignments.len()];
                let key = lines[i].split(" = ").next().unwrap_or_default().to_string();
                lines[i] = format!("{key} = {value}");
            }
        }
        Damage::FlipByte { at, mask } => {
            let mut bytes = text.into_bytes();
            if !bytes.is_empty() {
                let n = bytes.len();
                bytes[at % n] ^= mask | 1;
            }
            return bytes;
        }
        Damage::Cut(at) => {
            let mut bytes = text.into_bytes();
            bytes.truncate(at % (bytes.len() + 1));
            return bytes;
        }
        Damage::RemoveLine(_) => {}
    }
    let mut out = lines.join("\n");
    out.push('\n');
    out.into_bytes()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn recipe_reader_never_panics(which in any::<usize>(), damages in prop::collection::vec(damage(), 1..4)) {
        let recipes = builtins();
        let mut bytes = recipes[which % recipes.len()].clone().into_bytes();
        for d in &damages {
            // A byte flip may leave the text invalid UTF-8; later edits see it lossily, the
            // last one's bytes are written as they are.
            bytes = apply(String::from_utf8_lossy(&bytes).into_owned(), d);
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("recipe.toml");
        std::fs::write(&path, &bytes).unwrap();
        if let Ok(recipe) = Recipe::load(&path) {
            prop_assert!(recipe.dream.validate().is_ok(), "{recipe:?}");
        }
    }
}

/// The damage must not be so gentle that every case loads, nor so rough that none does: a
/// fuzz run that only ever sees one answer tests one path.
#[test]
fn the_damage_reaches_both_answers() {
    let mut ok = 0;
    let mut err = 0;
    let tmp = tempfile::tempdir().unwrap();
    let path = tmp.path().join("recipe.toml");
    for text in builtins() {
        std::fs::write(&path, text).unwrap();
        Recipe::load(&path).unwrap();
        ok += 1;
        for value in ["nan", "-1", "\"x\"", "[0.5, 0.2]"] {
            let damaged = format!("{text}\nmax_occlusion = {value}\n");
            std::fs::write(&path, damaged).unwrap();
            if Recipe::load(&path).is_err() {
                err += 1;
            }
        }
    }
    assert_eq!(ok, builtins().len());
    assert_eq!(err, 4 * builtins().len());
}
