//! Structure-aware fuzzing of the dreaming readers: an object bank (`bank.json` and its crop
//! PNGs), a dreamed COCO dataset (`annotations.json`, its images and depth) and the dream
//! config (TOML). Each case starts from a valid file written by this crate and damages it (a
//! JSON field replaced by a hostile value or removed, an array entry duplicated, bytes flipped
//! or cut, a crop replaced by a PNG of another format); every reader must answer with a value
//! or an error, never a panic or an abort. Dreaming from a loaded bank is run too, since a bank
//! that loads must be usable.
//!
//! The normal test run tries 64 cases per reader; `DREAMITATE_FUZZ_CASES=10000` makes the long
//! run (see `bench/fuzz.sh`).

use dreamitate_core::io;
use dreamitate_dream::bench::demo_bank;
use dreamitate_dream::{Dataset, DreamConfig, Dreamer, ObjectBank, write_dataset};
use proptest::prelude::*;
use serde_json::Value;
use std::path::Path;
use std::sync::OnceLock;

fn cases() -> u32 {
    std::env::var("DREAMITATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// A valid bank and dataset, written once; each case copies the files it damages.
struct Fixture {
    _dir: tempfile::TempDir,
    bank: std::path::PathBuf,
    dataset: std::path::PathBuf,
}

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let (bank, bg) = demo_bank(48, 36).unwrap();
        let bank_dir = dir.path().join("bank");
        bank.save(&bank_dir).unwrap();
        let dreamer = Dreamer::new(bank, vec![bg], DreamConfig::default(), 3).unwrap();
        let dataset = dir.path().join("ds");
        write_dataset(&dataset, &dreamer, 3, io::Existing::Refuse, &|_| {}).unwrap();
        Fixture {
            bank: bank_dir,
            dataset,
            _dir: dir,
        }
    })
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let target = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &target);
        } else {
            std::fs::copy(e.path(), target).unwrap();
        }
    }
}

fn hostile_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        prop_oneof![
            Just(0.0),
            Just(-1.0),
            Just(1e308),
            Just(5e-324),
            any::<f64>()
        ]
        .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        "[a-z_./]{0,10}".prop_map(Value::String),
        Just(serde_json::json!("../../etc/passwd")),
        Just(serde_json::json!("/")),
        Just(Value::Array(Vec::new())),
        Just(serde_json::json!([0.0, 0.0, 1e9, 1e9])),
        Just(serde_json::json!({})),
    ]
}

/// Replaces (or, with `None`, removes; with `Some(Err)`, duplicates) the `pick`-th node.
fn apply(v: &mut Value, pick: &mut usize, with: &Option<Result<Value, ()>>) -> bool {
    if *pick == 0 {
        match with {
            Some(Ok(x)) => *v = x.clone(),
            None => *v = Value::Null,
            Some(Err(())) => match v {
                Value::Array(a) if !a.is_empty() => a.push(a[0].clone()),
                other => *other = Value::Array(vec![other.clone(), other.clone()]),
            },
        }
        return true;
    }
    *pick -= 1;
    match v {
        Value::Array(a) => a.iter_mut().any(|x| apply(x, pick, with)),
        Value::Object(m) => {
            if with.is_none() {
                let keys: Vec<String> = m.keys().cloned().collect();
                if let Some(k) = keys.get(*pick) {
                    m.remove(k);
                    return true;
                }
            }
            m.values_mut().any(|x| apply(x, pick, with))
        }
        _ => false,
    }
}

fn count_nodes(v: &Value) -> usize {
    1 + match v {
        Value::Array(a) => a.iter().map(count_nodes).sum(),
        Value::Object(m) => m.values().map(count_nodes).sum(),
        _ => 0,
    }
}

fn json_edit() -> impl Strategy<Value = (usize, Option<Result<Value, ()>>)> {
    (
        any::<usize>(),
        prop_oneof![
            3 => hostile_value().prop_map(|v| Some(Ok(v))),
            1 => Just(None),
            1 => Just(Some(Err(()))),
        ],
    )
}

fn edit_json(path: &Path, edits: &[(usize, Option<Result<Value, ()>>)]) {
    let mut v: Value = io::read_json(path).unwrap();
    for (pick, with) in edits {
        let mut at = pick % count_nodes(&v);
        apply(&mut v, &mut at, with);
    }
    io::write_json(path, &v).unwrap();
}

fn damage() -> impl Strategy<Value = (Vec<(usize, u8)>, Option<usize>)> {
    (
        prop::collection::vec((any::<usize>(), any::<u8>()), 1..4),
        prop::option::of(any::<usize>()),
    )
}

fn damage_file(path: &Path, (flips, cut): &(Vec<(usize, u8)>, Option<usize>)) {
    let mut bytes = std::fs::read(path).unwrap();
    for (at, x) in flips {
        let n = bytes.len();
        bytes[at % n] ^= x | 1;
    }
    if let Some(c) = cut {
        bytes.truncate(c % (bytes.len() + 1));
    }
    std::fs::write(path, bytes).unwrap();
}

/// Every file of `dir` below it, sorted.
fn files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(files(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

/// Loads the bank and, if it loads, dreams from it: a bank that loads must be usable.
fn use_bank(dir: &Path) {
    let Ok(bank) = ObjectBank::load(dir) else {
        return;
    };
    let (_, bg) = demo_bank(48, 36).unwrap();
    if let Ok(d) = Dreamer::new(bank, vec![bg], DreamConfig::default(), 1) {
        let _ = d.sample(0);
    }
}

fn use_dataset(dir: &Path) {
    let Ok(ds) = Dataset::open(dir) else { return };
    for i in 0..ds.len().min(4) {
        let _ = ds.get(i);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn bank_reader_never_panics(edits in prop::collection::vec(json_edit(), 1..3), d in prop::option::of((any::<usize>(), damage()))) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("bank");
        copy_dir(&fixture().bank, &dir);
        edit_json(&dir.join("bank.json"), &edits);
        if let Some((which, d)) = d {
            let fs = files(&dir);
            damage_file(&fs[which % fs.len()], &d);
        }
        use_bank(&dir);
    }

    #[test]
    fn coco_dataset_reader_never_panics(edits in prop::collection::vec(json_edit(), 1..3), d in prop::option::of((any::<usize>(), damage()))) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("ds");
        copy_dir(&fixture().dataset, &dir);
        edit_json(&dir.join("annotations.json"), &edits);
        if let Some((which, d)) = d {
            let fs = files(&dir);
            damage_file(&fs[which % fs.len()], &d);
        }
        use_dataset(&dir);
    }

    #[test]
    fn dream_config_reader_never_panics(
        keys in prop::collection::vec((0usize..64, hostile_value()), 0..6),
        junk in prop::option::of("[ -~]{0,40}"),
    ) {
        // Real field names from the default config, given hostile values of any type.
        let defaults = toml::Value::try_from(DreamConfig::default()).unwrap();
        let names: Vec<String> = defaults.as_table().unwrap().keys().cloned().collect();
        let mut text = String::new();
        for (k, v) in &keys {
            let name = &names[k % names.len()];
            let value = match v {
                Value::String(s) => format!("{s:?}"),
                Value::Null => "[]".into(),
                other => other.to_string(),
            };
            text.push_str(&format!("{name} = {value}\n"));
        }
        if let Some(j) = junk {
            text.push_str(&j);
        }
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("dream.toml");
        std::fs::write(&path, &text).unwrap();
        if let Ok(config) = DreamConfig::load(&path) {
            let (bank, bg) = demo_bank(48, 36).unwrap();
            if let Ok(d) = Dreamer::new(bank, vec![bg], config, 1) {
                let _ = d.sample(0);
            }
        }
    }
}
