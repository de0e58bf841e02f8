//! retrofit-pipeline (to be written).
