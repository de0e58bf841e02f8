//! retrofit-refine (to be written).
