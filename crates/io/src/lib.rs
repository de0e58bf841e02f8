//! retrofit-io (to be written).
