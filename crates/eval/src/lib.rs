//! retrofit-eval (to be written).
