//! The real-time path: clocks, loop timing, the safety filter.

pub mod clock;
pub mod safety;
pub mod timing;

pub use clock::{Clock, RealtimeConfig, SimClock, WallClock, apply_realtime};
pub use safety::{Phase, SafetyConfig, SafetyFilter};
pub use timing::{Histogram, LoopStats};
