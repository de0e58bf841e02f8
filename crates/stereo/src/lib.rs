//! retrofit-stereo (to be written).
