//! Bird's-eye picture of one frame, rasterised into an RGB buffer (the caller encodes it).
