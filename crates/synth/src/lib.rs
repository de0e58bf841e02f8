//! retrofit-synth (to be written).
