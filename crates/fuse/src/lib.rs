//! retrofit-fuse (to be written).
