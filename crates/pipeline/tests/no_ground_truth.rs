//! The pipeline's stages cannot reach the simulator's ground truth: they take and return
//! `Recording`s, which have none, and this keeps the other door shut. It lives apart from the
//! library so that the names it forbids appear only here, in a test.
/// The stages take and return `Recording`s, which have no ground truth; this keeps the
/// other door shut too: no stage's code names a type or accessor that reaches it (their
/// tests may, to evaluate against it).
#[test]
fn no_stage_names_a_ground_truth_accessor() {
    // Every source file of the library, so a new stage file is checked without being listed.
    let src = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut sources = Vec::new();
    for entry in std::fs::read_dir(&src).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "rs") {
            let name = path.file_name().unwrap().to_string_lossy().into_owned();
            sources.push((name, std::fs::read_to_string(&path).unwrap()));
        }
    }
    assert!(
        sources.len() >= 6,
        "the library's sources were not found in {src:?}"
    );
    let forbidden = [
        "Episode::",
        "Episode}",
        "Episode,",
        ".instance(",
        "instance_id",
        "GroundTruth",
        "SegmentationTruth",
        "iou_against_ground_truth",
        "add_instance_distractors",
        "PerceptionKind::Gt",
        "colours_from_meta",
    ];
    for (file, src) in &sources {
        let code = src.split("#[cfg(test)]").next().unwrap_or(src);
        for f in forbidden {
            assert!(!code.contains(f), "{file} names `{f}` outside its tests");
        }
    }
}
