//! Loop timing: a fixed-bucket histogram (no allocation per sample) of tick-start jitter and
//! compute time, and deadline-miss counting.

/// Histogram of durations with 1 us buckets up to 10 ms, plus an overflow count and the max.
#[derive(Debug, Clone)]
pub struct Histogram {
    buckets: Vec<u64>,
    overflow: u64,
    count: u64,
    max: f64,
}

const BUCKETS: usize = 10_000;

impl Default for Histogram {
    fn default() -> Self {
        Self {
            buckets: vec![0; BUCKETS],
            overflow: 0,
            count: 0,
            max: 0.0,
        }
    }
}

impl Histogram {
    /// Adds a sample (seconds).
    pub fn record(&mut self, seconds: f64) {
        let us = (seconds.max(0.0) * 1e6).round() as usize;
        match self.buckets.get_mut(us) {
            Some(b) => *b += 1,
            None => self.overflow += 1,
        }
        self.count += 1;
        self.max = self.max.max(seconds);
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.count
    }

    /// Largest sample (s).
    pub fn max(&self) -> f64 {
        self.max
    }

    /// Forgets every sample (no allocation).
    pub fn clear(&mut self) {
        self.buckets.fill(0);
        self.overflow = 0;
        self.count = 0;
        self.max = 0.0;
    }

    /// The `p` quantile (0..1) in seconds, to 1 us.
    pub fn quantile(&self, p: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let rank = ((self.count as f64 - 1.0) * p).round() as u64;
        let mut seen = 0;
        for (us, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen > rank {
                return us as f64 * 1e-6;
            }
        }
        self.max
    }
}

/// Timing of the control loop.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    /// Ticks run.
    pub ticks: u64,
    /// |tick start - deadline|.
    pub jitter: Histogram,
    /// Time from tick start to the end of the driver command.
    pub compute: Histogram,
    /// Interval between consecutive tick starts.
    pub interval: Histogram,
    /// Ticks whose work ended after the next deadline.
    pub missed: u64,
    /// Current run of consecutive misses.
    pub consecutive_missed: u32,
    /// Longest run of consecutive misses.
    pub worst_consecutive: u32,
    /// The same figures since the last [`LoopStats::take_window`] (per-minute statistics).
    pub window: Window,
}

/// Tick statistics over a window of the run.
#[derive(Debug, Clone, Default)]
pub struct Window {
    /// Ticks in the window.
    pub ticks: u64,
    /// Missed deadlines in the window.
    pub missed: u64,
    /// Tick-start jitter in the window.
    pub jitter: Histogram,
    /// Compute time in the window.
    pub compute: Histogram,
}

/// What [`LoopStats::take_window`] reports of a window: ticks, misses, jitter p99, p99.9 and
/// max, compute p99 (seconds).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WindowFigures {
    /// Ticks.
    pub ticks: u64,
    /// Missed deadlines.
    pub missed: u64,
    /// Jitter p99 (s).
    pub jitter_p99: f64,
    /// Jitter p99.9 (s).
    pub jitter_p999: f64,
    /// Largest jitter (s).
    pub jitter_max: f64,
    /// Compute p99 (s).
    pub compute_p99: f64,
}

impl LoopStats {
    /// Records one tick: started `jitter` after its deadline, took `compute`, and ended
    /// `late` past the next deadline (<= 0 if in time).
    pub fn tick(&mut self, jitter: f64, compute: f64, interval: Option<f64>, late: f64) {
        self.ticks += 1;
        self.jitter.record(jitter.abs());
        self.compute.record(compute);
        self.window.ticks += 1;
        self.window.jitter.record(jitter.abs());
        self.window.compute.record(compute);
        if let Some(i) = interval {
            self.interval.record(i);
        }
        if late > 0.0 {
            self.missed += 1;
            self.window.missed += 1;
            self.consecutive_missed += 1;
            self.worst_consecutive = self.worst_consecutive.max(self.consecutive_missed);
        } else {
            self.consecutive_missed = 0;
        }
    }

    /// The window's figures; starts a new window.
    pub fn take_window(&mut self) -> WindowFigures {
        let w = &mut self.window;
        let figures = WindowFigures {
            ticks: w.ticks,
            missed: w.missed,
            jitter_p99: w.jitter.quantile(0.99),
            jitter_p999: w.jitter.quantile(0.999),
            jitter_max: w.jitter.max(),
            compute_p99: w.compute.quantile(0.99),
        };
        w.ticks = 0;
        w.missed = 0;
        w.jitter.clear();
        w.compute.clear();
        figures
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_and_miss_runs() {
        let mut h = Histogram::default();
        for us in 1..=1000 {
            h.record(us as f64 * 1e-6);
        }
        h.record(0.5);
        assert!((h.quantile(0.5) - 501e-6).abs() < 1e-12);
        assert!((h.quantile(0.99) - 991e-6).abs() < 1e-12);
        assert_eq!(h.max(), 0.5);
        assert_eq!(h.quantile(1.0), 0.5);
        let mut s = LoopStats::default();
        for late in [1.0, 1.0, -1.0, 1.0, 1.0, 1.0, -1.0] {
            s.tick(0.0, 0.0, None, late);
        }
        assert_eq!(
            (s.missed, s.worst_consecutive, s.consecutive_missed),
            (5, 3, 0)
        );
        // The window holds the same ticks until it is taken, then starts empty.
        s.tick(300e-6, 10e-6, None, -1.0);
        let w = s.take_window();
        assert_eq!((w.ticks, w.missed), (8, 5));
        assert!((w.jitter_max - 300e-6).abs() < 1e-12);
        s.tick(2e-6, 1e-6, None, 1.0);
        let w = s.take_window();
        assert_eq!((w.ticks, w.missed), (1, 1));
        assert!((w.jitter_max - 2e-6).abs() < 1e-12 && (w.jitter_p99 - 2e-6).abs() < 1e-12);
        assert_eq!((s.ticks, s.missed), (9, 6));
    }
}
