//! COCO AP on hand-made predictions equals the value worked out by hand.

use dreamitate_core::{BBox, Mask};
use dreamitate_detect::Detection;
use dreamitate_detect::eval::{EvalSet, GtObject};

const W: u32 = 40;
const H: u32 = 30;

fn rect(b: BBox) -> Mask {
    Mask::from_fn(W, H, |x, y| {
        (x as f32) >= b.x && (x as f32) < b.x1() && (y as f32) >= b.y && (y as f32) < b.y1()
    })
}

fn det(label: &str, score: f32, b: BBox) -> Detection {
    Detection {
        label: label.into(),
        score,
        bbox: b,
        mask: rect(b),
    }
}

fn gt(image: usize, label: usize, b: BBox) -> GtObject {
    GtObject {
        image,
        label,
        bbox: b,
        mask: rect(b),
        occluded_fraction: 0.0,
    }
}

#[test]
fn ap_of_hand_made_predictions() {
    let a = BBox::new(2.0, 3.0, 10.0, 8.0);
    let b = BBox::new(20.0, 10.0, 12.0, 12.0);
    let elsewhere = BBox::new(0.0, 20.0, 6.0, 6.0);
    // Two images; "a" is found perfectly in both; "b" is found in image 0 (score 0.9) but in
    // image 1 the detector fires elsewhere with a higher score (0.95).
    let set = EvalSet {
        labels: vec!["a".into(), "b".into()],
        images: vec![(W, H), (W, H)],
        gt: vec![gt(0, 0, a), gt(0, 1, b), gt(1, 0, a), gt(1, 1, b)],
        detections: vec![
            vec![det("a", 0.8, a), det("b", 0.9, b)],
            vec![det("a", 0.7, a), det("b", 0.95, elsewhere)],
        ],
    };
    let r = set.evaluate().unwrap();
    let ra = &r.per_label[0];
    for v in [
        ra.box_ap,
        ra.box_ap50,
        ra.box_ap75,
        ra.mask_ap,
        ra.mask_ap50,
        ra.mask_ap75,
    ] {
        assert!((v - 1.0).abs() < 1e-9, "{ra:?}");
    }
    // "b": ranked FP then TP, so precision 1/2 at recall 1/2 and recall 1 never reached. COCO
    // interpolates at the 101 recall points 0, 0.01, …, 1: the 51 points up to 0.5 get 0.5.
    let expected = 51.0 * 0.5 / 101.0;
    let rb = &r.per_label[1];
    for v in [
        rb.box_ap,
        rb.box_ap50,
        rb.box_ap75,
        rb.mask_ap,
        rb.mask_ap50,
        rb.mask_ap75,
    ] {
        assert!((v - expected).abs() < 1e-9, "{v} vs {expected}: {rb:?}");
    }
    assert!(
        (r.overall.box_ap50 - (1.0 + expected) / 2.0).abs() < 1e-9,
        "{:?}",
        r.overall
    );
    assert_eq!(ra.objects, 2);
    assert!(
        (rb.amodal_iou_half_occluded - 0.5).abs() < 1e-6,
        "one exact, one missed"
    );

    // Written as COCO results: one entry per detection with an RLE mask.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dets.json");
    set.write_results(&path).unwrap();
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let list = v.as_array().unwrap();
    assert_eq!(list.len(), 4);
    assert_eq!(list[1]["category_id"], 2);
    assert!(list[1]["segmentation"]["counts"].is_string());
}

#[test]
fn occlusion_bins_count_found_and_confident_objects() {
    let a = BBox::new(2.0, 3.0, 10.0, 8.0);
    let shifted = BBox::new(7.0, 3.0, 10.0, 8.0); // IoU 5·8 / (160 − 40) = 1/3
    let hidden = |g: GtObject, f: f32| GtObject {
        occluded_fraction: f,
        ..g
    };
    // Image 0: unoccluded, found exactly but unsure. Image 1: 20 % hidden, found. Image 2:
    // 60 % hidden, the box is a third off. Image 3: 40 % hidden, no detection returned.
    let set = EvalSet {
        labels: vec!["a".into()],
        images: vec![(W, H); 4],
        gt: vec![
            gt(0, 0, a),
            hidden(gt(1, 0, a), 0.2),
            hidden(gt(2, 0, a), 0.6),
            hidden(gt(3, 0, a), 0.4),
        ],
        detections: vec![
            vec![det("a", 0.3, a)],
            vec![det("a", 0.9, a)],
            vec![det("a", 0.9, shifted)],
            vec![],
        ],
    };
    let r = set.evaluate().unwrap();
    let bins: Vec<(usize, f64, f64, f64)> = r
        .by_occlusion
        .iter()
        .map(|b| {
            (
                b.objects,
                b.mean_amodal_iou,
                b.found_iou50,
                b.found_confident,
            )
        })
        .collect();
    assert_eq!(bins.len(), 5);
    let close = |x: f64, y: f64| (x - y).abs() < 1e-6;
    assert!(
        bins[0].0 == 1 && close(bins[0].1, 1.0) && close(bins[0].3, 0.0),
        "{bins:?}"
    );
    assert!(bins[1].0 == 1 && close(bins[1].3, 1.0), "{bins:?}");
    assert!(
        bins[2].0 == 1 && close(bins[2].1, 0.0) && close(bins[2].2, 0.0),
        "{bins:?}"
    );
    assert!(
        bins[3].0 == 1 && close(bins[3].1, 1.0 / 3.0) && close(bins[3].2, 0.0),
        "{bins:?}"
    );
    assert_eq!(bins[4].0, 0);
    // Amodal IoU of objects up to half hidden: 1, 1 and 0 (the missing one).
    assert!(
        close(r.overall.amodal_iou_half_occluded, 2.0 / 3.0),
        "{:?}",
        r.overall
    );
    // The empty 70–100 % bin is NaN, which JSON holds as null: the report reads back.
    assert!(bins[4].1.is_nan());
    let text = serde_json::to_string(&r).unwrap();
    assert!(text.contains("null"), "{text}");
    let back: dreamitate_detect::eval::EvalReport = serde_json::from_str(&text).unwrap();
    assert!(back.by_occlusion[4].mean_amodal_iou.is_nan());
    assert_eq!(back.overall, r.overall);
    assert_eq!(back.by_occlusion[..4], r.by_occlusion[..4]);
}

#[test]
fn mismatched_sets_are_errors() {
    let set = EvalSet {
        labels: vec!["a".into()],
        images: vec![(W, H)],
        gt: vec![],
        detections: vec![],
    };
    assert!(set.evaluate().is_err());
}
