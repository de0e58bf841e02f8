//! The backbone model contract, checked when a model is loaded.
//!
//! | name | shape | dtype |
//! |---|---|---|
//! | input `images` | `[S, 3, H, W]`, RGB in [0, 1] | f32 |
//! | `depth` | `[B, S, H, W, 1]` | f32 |
//! | `depth_conf` | `[B, S, H, W]` | f32 |
//! | `world_points` | `[B, S, H, W, 3]` | f32 |
//! | `world_points_conf` | `[B, S, H, W]` | f32 |
//! | `pose_enc` | `[B, S, 9]`: `[tx,ty,tz, qx,qy,qz,qw, fov_h, fov_w]` | f32 |
//! | `depth_head_features` (optional) | `[B, S, C, H, W]` | f32 |
//!
//! `B` must be 1 (or dynamic); `S`, `H`, `W` may be dynamic (`-1`). When `H`/`W` are fixed in
//! the input they must agree with the outputs' fixed dimensions.

use crate::OnnxError;

/// The element types the contract distinguishes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElemType {
    F32,
    Other,
}

/// One input or output as declared by the model (`-1` for a dynamic dimension).
#[derive(Debug, Clone, PartialEq)]
pub struct TensorDecl {
    pub name: String,
    pub elem: ElemType,
    /// `None` when the value is not a tensor.
    pub shape: Option<Vec<i64>>,
}

/// What the loader learned from a model that passed the contract.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ModelContract {
    /// `(height, width)` when the model has a fixed input size.
    pub fixed_size: Option<(usize, usize)>,
    /// Whether the model has a `depth_head_features` output.
    pub has_features: bool,
    /// The number of feature channels, when fixed.
    pub feature_channels: Option<usize>,
}

/// The names of the required outputs.
pub const REQUIRED_OUTPUTS: [&str; 5] = [
    "depth",
    "depth_conf",
    "world_points",
    "world_points_conf",
    "pose_enc",
];
/// The optional logits output.
pub const FEATURES_OUTPUT: &str = "depth_head_features";

fn dim_ok(d: i64, want: i64) -> bool {
    d < 0 || d == want
}

fn fmt_shape(s: &[i64]) -> String {
    let parts: Vec<String> = s
        .iter()
        .map(|&d| {
            if d < 0 {
                "?".to_string()
            } else {
                d.to_string()
            }
        })
        .collect();
    format!("[{}]", parts.join(", "))
}

/// Check declared inputs/outputs against the contract. `model` names the model in errors.
pub fn check_contract(
    model: &str,
    inputs: &[TensorDecl],
    outputs: &[TensorDecl],
) -> Result<ModelContract, OnnxError> {
    let err = |problem: String| OnnxError::Contract {
        model: model.to_string(),
        problem,
    };
    let names = |v: &[TensorDecl]| {
        v.iter()
            .map(|t| t.name.clone())
            .collect::<Vec<_>>()
            .join(", ")
    };
    let img = inputs.iter().find(|t| t.name == "images").ok_or_else(|| {
        err(format!(
            "no input named `images` (inputs: [{}])",
            names(inputs)
        ))
    })?;
    if inputs.len() != 1 {
        return Err(err(format!(
            "expected exactly one input `images`, got [{}]",
            names(inputs)
        )));
    }
    let get_f32 = |t: &TensorDecl, what: &str| -> Result<Vec<i64>, OnnxError> {
        if t.elem != ElemType::F32 {
            return Err(err(format!("{what} `{}` must be float32", t.name)));
        }
        t.shape
            .clone()
            .ok_or_else(|| err(format!("{what} `{}` is not a tensor", t.name)))
    };
    let s = get_f32(img, "input")?;
    if s.len() != 4 || !dim_ok(s[1], 3) {
        return Err(err(format!(
            "input `images` has shape {}, expected [S, 3, H, W]",
            fmt_shape(&s)
        )));
    }
    let (mut h, mut w) = (s[2], s[3]);

    let merge = |name: &str, which: &str, d: i64, slot: &mut i64| -> Result<(), OnnxError> {
        if d >= 0 {
            if *slot >= 0 && *slot != d {
                return Err(err(format!(
                    "output `{name}` has {which} = {d} but the input has {which} = {}",
                    *slot
                )));
            }
            *slot = d;
        }
        Ok(())
    };

    // (name, rank, expected shape, required last dimension)
    let specs: [(&str, usize, &str, Option<i64>); 5] = [
        ("depth", 5, "[B, S, H, W, 1]", Some(1)),
        ("depth_conf", 4, "[B, S, H, W]", None),
        ("world_points", 5, "[B, S, H, W, 3]", Some(3)),
        ("world_points_conf", 4, "[B, S, H, W]", None),
        ("pose_enc", 3, "[B, S, 9]", Some(9)),
    ];
    let missing: Vec<&str> = REQUIRED_OUTPUTS
        .iter()
        .copied()
        .filter(|n| !outputs.iter().any(|t| t.name == *n))
        .collect();
    if !missing.is_empty() {
        return Err(err(format!(
            "missing output(s) {} (outputs: [{}])",
            missing.join(", "),
            names(outputs)
        )));
    }
    for (name, rank, desc, last) in specs {
        let Some(t) = outputs.iter().find(|t| t.name == name) else {
            continue;
        };
        let sh = get_f32(t, "output")?;
        let bad =
            sh.len() != rank || !dim_ok(sh[0], 1) || last.is_some_and(|l| !dim_ok(sh[rank - 1], l));
        if bad {
            return Err(err(format!(
                "output `{name}` has shape {}, expected {desc} with B = 1",
                fmt_shape(&sh)
            )));
        }
        if name != "pose_enc" {
            merge(name, "H", sh[2], &mut h)?;
            merge(name, "W", sh[3], &mut w)?;
        }
    }
    let mut contract = ModelContract {
        fixed_size: None,
        has_features: false,
        feature_channels: None,
    };
    if let Some(t) = outputs.iter().find(|t| t.name == FEATURES_OUTPUT) {
        let sh = get_f32(t, "output")?;
        if sh.len() != 5 || !dim_ok(sh[0], 1) || sh[2] == 0 || sh[2] == 1 {
            return Err(err(format!(
                "output `{FEATURES_OUTPUT}` has shape {}, expected [B, S, C, H, W] with B = 1 and C >= 2",
                fmt_shape(&sh)
            )));
        }
        merge(FEATURES_OUTPUT, "H", sh[3], &mut h)?;
        merge(FEATURES_OUTPUT, "W", sh[4], &mut w)?;
        contract.has_features = true;
        contract.feature_channels = usize::try_from(sh[2]).ok();
    }
    if s[2] >= 0 && s[3] >= 0 {
        contract.fixed_size = Some((s[2] as usize, s[3] as usize));
    } else if s[2] >= 0 || s[3] >= 0 {
        return Err(err(format!(
            "input `images` has shape {}: H and W must be both fixed or both dynamic",
            fmt_shape(&s)
        )));
    }
    Ok(contract)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(name: &str, shape: &[i64]) -> TensorDecl {
        TensorDecl {
            name: name.into(),
            elem: ElemType::F32,
            shape: Some(shape.to_vec()),
        }
    }

    fn good_outputs(h: i64, w: i64) -> Vec<TensorDecl> {
        vec![
            t("depth", &[1, -1, h, w, 1]),
            t("depth_conf", &[1, -1, h, w]),
            t("world_points", &[1, -1, h, w, 3]),
            t("world_points_conf", &[1, -1, h, w]),
            t("pose_enc", &[1, -1, 9]),
        ]
    }

    #[test]
    fn accepts_dynamic_and_fixed_models() {
        let c = check_contract("m", &[t("images", &[-1, 3, -1, -1])], &good_outputs(-1, -1))
            .expect("ok");
        assert_eq!(
            c,
            ModelContract {
                fixed_size: None,
                has_features: false,
                feature_channels: None
            }
        );
        let mut outs = good_outputs(350, 518);
        outs.push(t(FEATURES_OUTPUT, &[1, -1, 32, 350, 518]));
        let c = check_contract("m", &[t("images", &[-1, 3, 350, 518])], &outs).expect("ok");
        assert_eq!(c.fixed_size, Some((350, 518)));
        assert!(c.has_features);
        assert_eq!(c.feature_channels, Some(32));
    }

    #[test]
    fn rejects_with_a_message_naming_the_problem() {
        let inp = [t("images", &[-1, 3, -1, -1])];
        let msg = |r: Result<ModelContract, OnnxError>| r.expect_err("must fail").to_string();
        // missing output
        let outs: Vec<TensorDecl> = good_outputs(-1, -1)
            .into_iter()
            .filter(|o| o.name != "world_points")
            .collect();
        let m = msg(check_contract("m", &inp, &outs));
        assert!(m.contains("missing output(s) world_points"), "{m}");
        // wrong rank
        let mut outs = good_outputs(-1, -1);
        outs[0] = t("depth", &[-1, -1, -1]);
        let m = msg(check_contract("m", &inp, &outs));
        assert!(m.contains("`depth` has shape [?, ?, ?]"), "{m}");
        // wrong last dim of pose
        let mut outs = good_outputs(-1, -1);
        outs[4] = t("pose_enc", &[1, -1, 7]);
        assert!(msg(check_contract("m", &inp, &outs)).contains("pose_enc"));
        // wrong dtype
        let mut outs = good_outputs(-1, -1);
        outs[1].elem = ElemType::Other;
        assert!(msg(check_contract("m", &inp, &outs)).contains("`depth_conf` must be float32"));
        // wrong input name / channels / extra input
        assert!(
            msg(check_contract(
                "m",
                &[t("x", &[-1, 3, -1, -1])],
                &good_outputs(-1, -1)
            ))
            .contains("no input named `images`")
        );
        assert!(
            msg(check_contract(
                "m",
                &[t("images", &[-1, 4, -1, -1])],
                &good_outputs(-1, -1)
            ))
            .contains("[S, 3, H, W]")
        );
        assert!(
            msg(check_contract(
                "m",
                &[t("images", &[-1, 3, -1, -1]), t("k", &[1])],
                &good_outputs(-1, -1)
            ))
            .contains("exactly one input")
        );
        // inconsistent fixed sizes
        assert!(
            msg(check_contract(
                "m",
                &[t("images", &[-1, 3, 350, 518])],
                &good_outputs(350, 512)
            ))
            .contains("W = 512")
        );
        // batch > 1
        let mut outs = good_outputs(-1, -1);
        outs[2] = t("world_points", &[2, -1, -1, -1, 3]);
        assert!(msg(check_contract("m", &inp, &outs)).contains("B = 1"));
        // one-channel features
        let mut outs = good_outputs(-1, -1);
        outs.push(t(FEATURES_OUTPUT, &[1, -1, 1, -1, -1]));
        assert!(msg(check_contract("m", &inp, &outs)).contains("C >= 2"));
    }
}
