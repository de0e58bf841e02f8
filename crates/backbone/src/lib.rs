//! retrofit-backbone (to be written).
