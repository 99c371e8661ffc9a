//! Bad paths given to the dreaming inputs are named for what they are.

use dreamitate_dream::load_backgrounds;

#[test]
fn a_background_that_does_not_exist_is_named_as_missing() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nonexistent");
    let err = load_backgrounds(std::slice::from_ref(&missing), &[0], 0, false).unwrap_err();
    let text = err.to_string();
    assert!(
        text.contains("no such episode, folder or PNG image") && text.contains("nonexistent"),
        "{text}"
    );
}
