/// A 3-D point readable as f64 coordinates; implemented for `[f32; 3]` and `[f64; 3]` so that
/// the estimators take either without a conversion copy.
pub trait Point3: Copy + Send + Sync {
    fn xyz(&self) -> [f64; 3];
}

impl Point3 for [f64; 3] {
    #[inline(always)]
    fn xyz(&self) -> [f64; 3] {
        *self
    }
}

impl Point3 for [f32; 3] {
    #[inline(always)]
    fn xyz(&self) -> [f64; 3] {
        [self[0] as f64, self[1] as f64, self[2] as f64]
    }
}
