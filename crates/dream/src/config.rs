//! Ranges of the random choices made for each dreamed image, readable from a TOML file.
//!
//! [`DreamConfig::paper`] is the authors' first generator (`REFERENCES.md`): 3 objects,
//! rotation U(−100°, 100°), scale U(0.4, 1.6), intensity ×U(0.7, 1.0), whole-image brightness
//! ×U(0.4, 1.0); their later additions (flips, contrast 0.8–1.2) are on too. Gaussian noise and
//! edge blur are off: neither is in the paper's generator, and no blending is the mode the
//! ~0.7 s-per-image Python reference is timed with.
//!
//! The default is what trained the best detector on the simulator's demonstrations (held-out
//! box and mask AP, session 3): the paper's generator with sizes and rotations the fixed view
//! actually shows (scale U(0.75, 1.2), rotation ±25°: the objects stand upright, and the wide
//! scale range biased the amodal size of hidden objects), 2–4 objects, 1–4 distractors that
//! may really hide objects ("drop", up to 80 %), half of them placed over an object, brightness
//! ×U(0.6, 1.1). (`objects_on_scene` stays off: it cost the bowl 0.08 box AP50 in one
//! 1200-step run.) The scale is relative to the bank's crops, which are cut in the view the
//! detector works in, so the range held when the default view zoomed from a 50° to a 30° field
//! (the objects' sizes relative to their crops do not change). In the 30° view, 80 % instead of
//! half of the distractors over objects measured mixed in one 1200-step run (Block-in-Bowl box
//! AP50 red cube 0.74 → 0.84, bowl 0.93 → 0.88, box AP75 lower for every label but the tower),
//! so half stays. **Held objects** (`held_probability`, off by default; `held_cover` 0.4–0.9
//! when on): a robot or hand crop drawn for a distractor pasted after an object holds it from
//! above, its lowest rows (the fingers) 40–90 % of the object's height down. The detector's box
//! of a carried cube stopped where the fingers or the hand began (its top 3–4 px low on
//! average, 5–6 px under a hand), since no dreamed image showed an object whose top and sides
//! are hidden by something reaching down from above. Merged detector, 1,200 steps, the 30°
//! view, mean of seeds 0–2, without → with: red cube box AP50 0.72 → 0.91 (Block-in-Bowl),
//! 0.74 → 0.91 (Block-on-Block), 0.70 → 0.90 (Block-in-Bowl with black-outs), box AP75
//! +0.04–0.08, amodal
//! IoU up to 50 % hidden 0.66 → 0.71 / 0.63 → 0.69; no other label lost more than its seed
//! spread (ring box AP75 0.59 → 0.55, per seed −0.20 / −0.18 / +0.25). Covering only the top
//! 15–50 % measured mixed (seeds 0–1: red cube box AP50 +0.10, the top offset unchanged at
//! seed 0): in the recordings the fingers reach down the cube's sides. Downstream, holding
//! *every* label hurt: with the pipeline's 2,400-step per-task detectors (one detector seed,
//! `experiment`, 3 updates, 20 held-out starts, 10 learning seeds) held objects at 0.4 took
//! Block-on-Block from 68 ± 29 % to 89 ± 13 %, but Block-in-Bowl from 90 ± 8 % to 18 ± 15 %:
//! the held cube's centroid improved (median 9.0 → 6.5 mm on the demonstration) while the
//! bowl's, the anchor, got worse (6.4 → 11.6 mm at 40–60 % visible). No demonstration holds
//! the anchor, so `held_labels` names the objects that may be held; holding only the carried
//! red cube, Block-in-Bowl is 92 ± 6 % (detector + centroids; 88 ± 11 % without held objects)
//! and Block-on-Block 95 ± 5 % (88 ± 13 % holding both cubes), and holding the ring,
//! Ring-on-Tower 99 ± 2 % (97 ± 6 %). Off by default, since which object is carried is the
//! task's to say; the pipeline's plans name it. Every field may be
//! omitted; omitted fields take these defaults:
//!
//! ```toml
//! min_objects = 1
//! max_objects = 3
//! rotation_deg = [-30.0, 30.0]
//! scale = [0.7, 1.3]
//! edge_blur_probability = 0.5
//! [per_label_max]
//! red_block = 2
//! ```

use crate::error::DreamError;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// Most pastes of any kind per image that a configuration may ask for.
pub const MAX_PASTES: usize = 1000;

/// What happens to an object hidden more than `max_occlusion` by later pastes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum OcclusionPolicy {
    /// Try another placement for the occluding paste (up to `placement_tries`), as
    /// Cut-Paste-Learn's rejection of hiding placements; if none works, drop the label.
    #[default]
    Replace,
    /// Keep the pixels but drop the hidden object's label.
    Drop,
}

/// Ranges and probabilities of the dreaming augmentations. `[a, b]` means uniform in [a, b].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DreamConfig {
    /// Labelled objects per image, uniform in `min_objects..=max_objects` (capped by what the
    /// bank and the per-label limits allow).
    pub min_objects: usize,
    pub max_objects: usize,
    /// Most copies of one label per image. Labels are instances, hence 1.
    pub max_per_label: usize,
    /// Per-label override of `max_per_label`.
    pub per_label_max: BTreeMap<String, usize>,
    /// Distractor crops per image (only when the bank has distractors). Cut-Paste-Learn: 2–4.
    pub distractors: [usize; 2],
    /// Probability that a distractor is placed over a labelled object already on the canvas
    /// (its centre within the object's box grown by the distractor's half size) rather than
    /// anywhere. Distractors placed anywhere rarely touch the small task objects, while in a
    /// demonstration the arm or the hand holds the carried object and an occluder panel stands
    /// in front of the bowl: this is what makes partly hidden objects common in dreamed images.
    pub distractor_near_object: f32,
    /// Probability that a distractor pasted after a labelled object *holds* one of them: a
    /// crop named in `holders` is placed with the middle of its lowest rows horizontally near
    /// the object's centre and its lower edge a fraction `held_cover` of the object's height
    /// below the object's top, so it covers the top and reaches upwards as an arm or a hand
    /// coming down from above does. The detector's box of a held cube stopped at the fingers
    /// (2–5 px short at the top) because no dreamed image showed an object whose top is hidden
    /// by a thin thing from above; random and near-object placements cover random sides. The
    /// held object itself is pasted anywhere (`objects_on_scene` off), so it is as often off
    /// the table as a carried one. Replaces `distractor_near_object`'s draw for that paste.
    pub held_probability: f32,
    /// Fraction of the held object's height, from its top, down to which the holder reaches.
    /// The default 0.4–0.9 is what the recordings show (the gripper's fingers and the hand
    /// reach down most of a carried cube's side); 0.15–0.5 helped less (module docs).
    pub held_cover: [f32; 2],
    /// Names of the distractor crops that may hold an object (`bank distractors` names the
    /// arm `robot` and the human hand `hand`); empty: any distractor. A bank without any of
    /// them dreams no held object (`Dreamer::holder_count` says how many it has).
    pub holders: Vec<String>,
    /// Labels of the objects a holder may hold; empty: any label. A task's carried object is
    /// the only one a demonstrator's arm or hand covers from above, and dreaming the anchor
    /// held too teaches the detector that the anchor's top may be hidden, which cost the bowl's
    /// centroid when every label could be held (module docs).
    pub held_labels: Vec<String>,
    /// Place labelled objects only where the background has depth (their centre on the table
    /// or another part of the scene, not on the depthless sky), redrawing the position up to
    /// 20 times. Task objects in the demonstrations stand on the table or are carried above
    /// it; pasted over the sky they taught the detector that a bowl can float there, and it
    /// took the white arm's links against the sky for the bowl. Distractors go anywhere.
    pub objects_on_scene: bool,
    /// Scale factor applied to a crop, relative to its size in its source frame (and to the
    /// background's resolution when that differs from the source frame's).
    pub scale: [f32; 2],
    /// In-plane rotation in degrees.
    pub rotation_deg: [f32; 2],
    pub flip_probability: f32,
    /// Per-object intensity factor.
    pub intensity: [f32; 2],
    /// Per-object contrast factor around the crop's mean.
    pub contrast: [f32; 2],
    /// Per-object, per-channel colour gain (1 = none).
    pub colour_gain: [f32; 2],
    /// Largest fraction of an object's width or height that may lie outside the image.
    /// 0 keeps objects whole; Cut-Paste-Learn allows 0.25.
    pub max_truncation: f32,
    /// Probability that a paste's edge is blended with a Gaussian-blurred alpha.
    pub edge_blur_probability: f32,
    /// Sigma in pixels of the edge blur (Cut-Paste-Learn: 5×5 kernel, sigma 2).
    pub edge_blur_sigma: f32,
    /// Whole-image brightness factor.
    pub brightness: [f32; 2],
    /// Probability of adding Gaussian noise to an image.
    pub noise_probability: f32,
    /// Noise standard deviation in 0–255 units.
    pub noise_std: [f32; 2],
    /// Objects hidden more than this fraction by later pastes are re-placed or dropped.
    pub max_occlusion: f32,
    pub occlusion_policy: OcclusionPolicy,
    /// Placement attempts per paste under [`OcclusionPolicy::Replace`].
    pub placement_tries: usize,
    /// A paste's depth is moved towards the camera until it is at least this far (metres) in
    /// front of everything it covers, so depth agrees with the paste order.
    pub depth_margin: f32,
}

impl Default for DreamConfig {
    fn default() -> Self {
        Self {
            min_objects: 2,
            max_objects: 4,
            distractors: [1, 4],
            distractor_near_object: 0.5,
            held_cover: [0.4, 0.9],
            scale: [0.75, 1.2],
            rotation_deg: [-25.0, 25.0],
            brightness: [0.6, 1.1],
            max_occlusion: 0.8,
            occlusion_policy: OcclusionPolicy::Drop,
            ..Self::paper()
        }
    }
}

impl DreamConfig {
    /// The authors' first generator's ranges (see the module documentation): what the speed
    /// comparison with their Python reference should dream.
    pub fn paper() -> Self {
        Self {
            min_objects: 3,
            max_objects: 3,
            max_per_label: 1,
            per_label_max: BTreeMap::new(),
            distractors: [2, 4],
            distractor_near_object: 0.0,
            held_probability: 0.0,
            held_cover: [0.15, 0.5],
            holders: vec!["robot".into(), "hand".into()],
            held_labels: Vec::new(),
            objects_on_scene: false,
            scale: [0.4, 1.6],
            rotation_deg: [-100.0, 100.0],
            flip_probability: 0.5,
            intensity: [0.7, 1.0],
            contrast: [0.8, 1.2],
            colour_gain: [0.9, 1.1],
            max_truncation: 0.0,
            edge_blur_probability: 0.0,
            edge_blur_sigma: 2.0,
            brightness: [0.4, 1.0],
            noise_probability: 0.0,
            noise_std: [2.0, 8.0],
            max_occlusion: 0.9,
            occlusion_policy: OcclusionPolicy::Replace,
            placement_tries: 10,
            depth_margin: 0.005,
        }
    }

    /// Parses a TOML document; unknown keys are errors so a typo is not silently ignored.
    pub fn from_toml_str(text: &str) -> Result<Self, DreamError> {
        let cfg: Self = toml::from_str(text).map_err(|e| DreamError::Config(e.to_string()))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and validates a TOML file.
    pub fn load(path: &Path) -> Result<Self, DreamError> {
        let text = std::fs::read_to_string(path).map_err(|e| DreamError::io(path, e))?;
        Self::from_toml_str(&text).map_err(|e| match e {
            DreamError::Config(m) => DreamError::Config(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// Checks every range and probability.
    pub fn validate(&self) -> Result<(), DreamError> {
        let err = |m: String| Err(DreamError::Config(m));
        let range = |name: &str, r: [f32; 2], lo: f32, hi: f32| -> Result<(), DreamError> {
            if !(r[0].is_finite() && r[1].is_finite() && r[0] <= r[1] && r[0] >= lo && r[1] <= hi) {
                return Err(DreamError::Config(format!(
                    "{name} = [{}, {}] must be an increasing pair within [{lo}, {hi}]",
                    r[0], r[1]
                )));
            }
            Ok(())
        };
        let prob = |name: &str, p: f32| -> Result<(), DreamError> {
            if !(0.0..=1.0).contains(&p) {
                return Err(DreamError::Config(format!(
                    "{name} = {p} must lie in [0, 1]"
                )));
            }
            Ok(())
        };
        if self.min_objects == 0 || self.max_objects < self.min_objects {
            return err(format!(
                "objects per image must satisfy 1 <= min_objects ({}) <= max_objects ({})",
                self.min_objects, self.max_objects
            ));
        }
        // Bounds that keep a typo from asking for millions of pastes per image.
        let most = self
            .per_label_max
            .values()
            .chain([&self.max_per_label, &self.max_objects, &self.distractors[1]])
            .copied()
            .max()
            .unwrap_or(0);
        if most > MAX_PASTES {
            return err(format!(
                "at most {MAX_PASTES} objects, distractors or copies of a label per image (got {most})"
            ));
        }
        if self.max_per_label == 0 && self.per_label_max.values().all(|&v| v == 0) {
            return err("max_per_label is 0, so no object could ever be pasted".into());
        }
        if self.distractors[0] > self.distractors[1] {
            return err("distractors = [min, max] must be increasing".into());
        }
        range("scale", self.scale, 1e-3, 100.0)?;
        range("rotation_deg", self.rotation_deg, -360.0, 360.0)?;
        range("intensity", self.intensity, 0.0, 10.0)?;
        range("contrast", self.contrast, 0.0, 10.0)?;
        range("colour_gain", self.colour_gain, 0.0, 10.0)?;
        range("brightness", self.brightness, 0.0, 10.0)?;
        range("noise_std", self.noise_std, 0.0, 255.0)?;
        prob("flip_probability", self.flip_probability)?;
        prob("edge_blur_probability", self.edge_blur_probability)?;
        prob("noise_probability", self.noise_probability)?;
        prob("max_occlusion", self.max_occlusion)?;
        prob("distractor_near_object", self.distractor_near_object)?;
        prob("held_probability", self.held_probability)?;
        range("held_cover", self.held_cover, 0.0, 1.0)?;
        if self.held_cover[1] <= 0.0 {
            return err("held_cover must reach above 0 (a holder must cover something)".into());
        }
        if !(0.0..0.5).contains(&self.max_truncation) {
            return err(format!(
                "max_truncation = {} must lie in [0, 0.5)",
                self.max_truncation
            ));
        }
        if !(self.edge_blur_sigma.is_finite()
            && self.edge_blur_sigma > 0.0
            && self.edge_blur_sigma <= 20.0)
        {
            return err("edge_blur_sigma must lie in (0, 20] pixels".into());
        }
        if self.placement_tries == 0 {
            return err("placement_tries must be at least 1".into());
        }
        if !(self.depth_margin.is_finite() && self.depth_margin >= 0.0) {
            return err("depth_margin must be non-negative".into());
        }
        Ok(())
    }

    /// Most copies of `label` per image.
    pub fn max_for(&self, label: &str) -> usize {
        self.per_label_max
            .get(label)
            .copied()
            .unwrap_or(self.max_per_label)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_overrides_some_fields_and_rejects_typos() {
        let cfg = DreamConfig::from_toml_str(
            "min_objects = 1\nscale = [0.7, 1.3]\n[per_label_max]\nred = 2\n",
        )
        .unwrap();
        assert_eq!(cfg.min_objects, 1);
        assert_eq!(cfg.scale, [0.7, 1.3]);
        assert_eq!(cfg.max_for("red"), 2);
        assert_eq!(cfg.max_for("blue"), 1);
        assert_eq!(cfg.rotation_deg, DreamConfig::default().rotation_deg);
        let err = DreamConfig::from_toml_str("scael = [1.0, 2.0]").unwrap_err();
        assert!(err.to_string().contains("scael"), "{err}");
        let err = DreamConfig::from_toml_str("scale = [2.0, 1.0]").unwrap_err();
        assert!(err.to_string().contains("scale"), "{err}");
        assert!(DreamConfig::from_toml_str("max_occlusion = 1.5").is_err());
        assert!(DreamConfig::from_toml_str("max_objects = 5000").is_err());
    }

    #[test]
    fn default_round_trips_through_toml() {
        let text = toml::to_string(&DreamConfig::default()).unwrap();
        assert_eq!(
            DreamConfig::from_toml_str(&text).unwrap(),
            DreamConfig::default()
        );
    }
}
