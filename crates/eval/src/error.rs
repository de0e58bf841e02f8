use thiserror::Error;

#[derive(Debug, Error, Clone, PartialEq)]
pub enum EvalError {
    #[error("invalid options: {0}")]
    InvalidOptions(String),
    #[error("empty input: {0}")]
    EmptyInput(String),
    #[error("view {view}: prediction is {pred_w}x{pred_h} but ground truth is {gt_w}x{gt_h}")]
    SizeMismatch {
        view: usize,
        pred_w: usize,
        pred_h: usize,
        gt_w: usize,
        gt_h: usize,
    },
    #[error("{pred} predicted views but {gt} ground-truth views")]
    ViewCountMismatch { pred: usize, gt: usize },
    #[error("too many points: {0}")]
    TooManyPoints(usize),
    #[error(transparent)]
    Align(#[from] retrofit_align::AlignError),
}
