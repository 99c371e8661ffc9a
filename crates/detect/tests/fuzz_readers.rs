//! Structure-aware fuzzing of the model-directory reader: `config.json` and
//! `model.safetensors`. Each case starts from a valid model written by this crate and damages
//! it (a config field replaced by a hostile value or removed, the safetensors header or data
//! bytes flipped or cut, a tensor's values made non-finite); loading must give a detector or
//! an error, never a panic or an abort, and a detector that loads must run on a frame.
//!
//! The normal test run tries 64 cases; `DREAMITATE_FUZZ_CASES=10000` makes the long run (see
//! `bench/fuzz.sh`).

use dreamitate_core::{Frame, RgbImage, io};
use dreamitate_detect::model::Net;
use dreamitate_detect::{Detector, ModelConfig};
use proptest::prelude::*;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

fn cases() -> u32 {
    std::env::var("DREAMITATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

/// A valid model of two labels at 32x24, written once.
fn model_dir() -> &'static (tempfile::TempDir, PathBuf) {
    static M: OnceLock<(tempfile::TempDir, PathBuf)> = OnceLock::new();
    M.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let config = ModelConfig::new(vec!["a".into(), "b".into()], 32, 24);
        let net = Net::new(&config, 1, &dreamitate_detect::device());
        let out = dir.path().join("m");
        Detector::from_net(config, &net).save(&out).unwrap();
        (dir, out)
    })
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
            Just(8.0),
            Just(100000.0),
            any::<f64>()
        ]
        .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        "[a-z0-9_-]{0,12}".prop_map(Value::String),
        Just(serde_json::json!("dreamitate-centre-mask-v3")),
        Just(serde_json::json!([8, 8, 8])),
        Just(serde_json::json!([4096, 4096, 4096])),
        Just(Value::Array(Vec::new())),
    ]
}

/// Replaces (or, with `None`, removes) the `pick`-th node of the document.
fn apply(v: &mut Value, pick: &mut usize, with: &Option<Value>) -> bool {
    if *pick == 0 {
        *v = with.clone().unwrap_or(Value::Null);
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

fn copy_model(to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(&model_dir().1).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// Loads the model and, if it loads, runs it on a frame.
fn use_model(dir: &Path) {
    let Ok(d) = Detector::load(dir) else { return };
    let frame = Frame::new(
        RgbImage::new(40, 30),
        dreamitate_core::episode::constant_depth(40, 30, 0.6),
    )
    .unwrap();
    let _ = d.detect(&frame);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn model_config_reader_never_panics(edits in prop::collection::vec((any::<usize>(), prop::option::of(hostile_value())), 1..3)) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("m");
        copy_model(&dir);
        let path = dir.join("config.json");
        let mut v: Value = io::read_json(&path).unwrap();
        for (pick, with) in &edits {
            let mut at = pick % count_nodes(&v);
            apply(&mut v, &mut at, with);
        }
        io::write_json(&path, &v).unwrap();
        use_model(&dir);
    }

    #[test]
    fn safetensors_reader_never_panics(
        flips in prop::collection::vec((any::<usize>(), any::<u8>()), 1..4),
        in_header in any::<bool>(),
        cut in prop::option::of(any::<usize>()),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("m");
        copy_model(&dir);
        let path = dir.join("model.safetensors");
        let mut bytes = std::fs::read(&path).unwrap();
        // The header (its length, then JSON) is where structure lives; the rest is data.
        let header = (u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize + 8).min(bytes.len());
        for (at, x) in &flips {
            let i = if in_header { at % header } else { at % bytes.len() };
            bytes[i] ^= x | 1;
        }
        if let Some(c) = cut {
            bytes.truncate(c % (bytes.len() + 1));
        }
        std::fs::write(&path, bytes).unwrap();
        use_model(&dir);
    }
}
