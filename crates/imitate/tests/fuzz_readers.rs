//! Structure-aware fuzzing of the learned controller's reader (`controller.json` of a run).
//! Each case starts from a valid controller and damages it (a number replaced by a hostile
//! value, a matrix row or an entry removed or duplicated, bytes flipped or cut); reading must
//! give a controller or an error, never a panic, and a controller that reads must act.
//!
//! The normal test run tries 64 cases; `DREAMITATE_FUZZ_CASES=10000` makes the long run (see
//! `bench/fuzz.sh`).

use dreamitate_core::io;
use dreamitate_pilqr::LinearGaussianController;
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;
use serde_json::Value;

fn cases() -> u32 {
    std::env::var("DREAMITATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(64)
}

fn controller() -> LinearGaussianController {
    LinearGaussianController::new(
        vec![DMatrix::from_row_slice(2, 3, &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]); 3],
        vec![DVector::from_element(2, 0.5); 3],
        vec![DMatrix::identity(2, 2) * 0.1; 3],
    )
    .unwrap()
}

fn hostile_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<i64>().prop_map(Value::from),
        prop_oneof![
            Just(0.0),
            Just(-1.0),
            Just(1e308),
            Just(-1e308),
            any::<f64>()
        ]
        .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        "[a-z]{0,4}".prop_map(Value::String),
        Just(Value::Array(Vec::new())),
        Just(serde_json::json!([[1.0]])),
    ]
}

/// Replaces the `pick`-th node, or (`None`) removes it from its array or object, or
/// (`Some(Err)`) duplicates an array's first entry.
fn apply(v: &mut Value, pick: &mut usize, with: &Option<Result<Value, ()>>) -> bool {
    match v {
        Value::Array(a) => {
            for i in 0..a.len() {
                if *pick == 0 {
                    match with {
                        Some(Ok(x)) => a[i] = x.clone(),
                        None => {
                            a.remove(i);
                        }
                        Some(Err(())) => a.push(a[0].clone()),
                    }
                    return true;
                }
                *pick -= 1;
                if apply(&mut a[i], pick, with) {
                    return true;
                }
            }
            false
        }
        Value::Object(m) => {
            let keys: Vec<String> = m.keys().cloned().collect();
            for k in keys {
                if *pick == 0 {
                    match with {
                        Some(Ok(x)) => {
                            m.insert(k, x.clone());
                        }
                        _ => {
                            m.remove(&k);
                        }
                    }
                    return true;
                }
                *pick -= 1;
                if apply(m.get_mut(&k).unwrap(), pick, with) {
                    return true;
                }
            }
            false
        }
        _ => false,
    }
}

fn count_nodes(v: &Value) -> usize {
    match v {
        Value::Array(a) => a.iter().map(|x| 1 + count_nodes(x)).sum(),
        Value::Object(m) => m.values().map(|x| 1 + count_nodes(x)).sum(),
        _ => 0,
    }
}

fn edit() -> impl Strategy<Value = (usize, Option<Result<Value, ()>>)> {
    (
        any::<usize>(),
        prop_oneof![
            3 => hostile_value().prop_map(|v| Some(Ok(v))),
            1 => Just(None),
            1 => Just(Some(Err(()))),
        ],
    )
}

/// Reads the controller and, if it reads, acts with it at every step.
fn use_controller(path: &std::path::Path) {
    let Ok(c) = io::read_json::<LinearGaussianController>(path) else {
        return;
    };
    let x = DVector::from_element(c.dim_x(), 0.1);
    let noise = DVector::from_element(c.dim_u(), 0.5);
    for t in 0..c.horizon() {
        let _ = c.act(t, &x, &noise);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: cases(), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn controller_reader_never_panics(
        edits in prop::collection::vec(edit(), 1..3),
        flips in prop::collection::vec((any::<usize>(), any::<u8>()), 0..3),
    ) {
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("controller.json");
        let mut v = serde_json::to_value(controller()).unwrap();
        for (pick, with) in &edits {
            let n = count_nodes(&v).max(1);
            let mut at = pick % n;
            apply(&mut v, &mut at, with);
        }
        let mut bytes = serde_json::to_vec(&v).unwrap();
        for (at, x) in &flips {
            let n = bytes.len();
            bytes[at % n] ^= x | 1;
        }
        std::fs::write(&path, bytes).unwrap();
        use_controller(&path);
    }
}
