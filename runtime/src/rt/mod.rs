//! The real-time path: clocks, loop timing, the safety filter, and the stop signal.

pub mod clock;
pub mod safety;
pub mod signal;
pub mod timing;

pub use clock::{
    Clock, RealtimeConfig, RobotClock, SimClock, WallClock, apply_realtime, helper_thread,
    keep_off_loop_cpu, reserve_loop_cpu,
};
pub use safety::{Phase, SafetyConfig, SafetyFilter};
pub use signal::{install_signal_handlers, terminate_requested};
pub use timing::{Histogram, LoopStats, WindowFigures};
