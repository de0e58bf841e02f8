//! retrofit-select (to be written).
