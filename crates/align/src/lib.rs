//! retrofit-align (to be written).
