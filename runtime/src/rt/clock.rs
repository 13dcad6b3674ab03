//! Clocks: the loop waits for absolute deadlines on a [`Clock`].

/// Time source of the control loop. Deadlines are absolute, in seconds since the clock's start.
pub trait Clock {
    /// Seconds since the clock started.
    fn now(&self) -> f64;
    /// Sleeps until `deadline` (no-op if it has passed). Real-time: no allocation.
    fn sleep_until(&mut self, deadline: f64);
    /// Whether deadlines are in real time (a missed one is a real overrun).
    fn is_wall(&self) -> bool;
}

/// `CLOCK_MONOTONIC` with `clock_nanosleep(TIMER_ABSTIME)`: no drift, a late tick does not shift
/// the ones after it.
pub struct WallClock {
    start: libc::timespec,
    /// Seconds before each deadline at which the sleep ends and the clock is polled instead
    /// (0: sleep the whole way).
    spin: f64,
}

fn monotonic() -> libc::timespec {
    let mut t = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `t` is a valid timespec to write into; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut t) };
    t
}

impl WallClock {
    /// A clock whose zero is now. Sets the calling thread's timer slack to 1 ns (Linux's
    /// default of 50 us would add that much to every wake-up).
    pub fn start() -> Self {
        Self::with_spin(0.0)
    }

    /// The same clock, which sleeps until `spin` seconds before each deadline and then polls
    /// the clock (vDSO, no syscall) until the deadline: the wake-up's latency is then spent
    /// before the deadline, at the price of `spin` seconds of CPU per tick.
    pub fn with_spin(spin: f64) -> Self {
        // SAFETY: PR_SET_TIMERSLACK takes a plain integer.
        unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
        Self {
            start: monotonic(),
            spin: spin.max(0.0),
        }
    }

    fn sleep_until_abs(&self, deadline: f64) {
        let ns = (deadline * 1e9) as i64 + self.start.tv_nsec;
        let t = libc::timespec {
            tv_sec: self.start.tv_sec + ns.div_euclid(1_000_000_000),
            tv_nsec: ns.rem_euclid(1_000_000_000),
        };
        // SAFETY: valid timespec; a null remainder is allowed with TIMER_ABSTIME.
        while unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &t,
                std::ptr::null_mut(),
            )
        } == libc::EINTR
        {}
    }
}

impl Default for WallClock {
    fn default() -> Self {
        Self::start()
    }
}

impl Clock for WallClock {
    fn now(&self) -> f64 {
        let t = monotonic();
        (t.tv_sec - self.start.tv_sec) as f64 + (t.tv_nsec - self.start.tv_nsec) as f64 * 1e-9
    }

    fn sleep_until(&mut self, deadline: f64) {
        // Without a spin the sleep ends at the deadline and the poll returns at once.
        let wake = deadline - self.spin;
        if self.now() < wake {
            self.sleep_until_abs(wake);
        }
        while self.now() < deadline {
            std::hint::spin_loop();
        }
    }

    fn is_wall(&self) -> bool {
        true
    }
}

/// Simulated time: it advances to each deadline at once, so the loop runs as fast as the CPU
/// allows and every run with the same seed is the same.
#[derive(Debug, Default)]
pub struct SimClock {
    now: f64,
}

impl Clock for SimClock {
    fn now(&self) -> f64 {
        self.now
    }

    fn sleep_until(&mut self, deadline: f64) {
        self.now = self.now.max(deadline);
    }

    fn is_wall(&self) -> bool {
        false
    }
}

/// Real-time settings of the process, applied where the OS allows.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// `SCHED_FIFO` priority 1-99 for the control thread; 0 leaves the scheduler alone.
    pub fifo_priority: i32,
    /// Lock all memory (`mlockall`) so the loop never page-faults.
    pub lock_memory: bool,
    /// Pin the control thread to this CPU; -1 leaves it free.
    pub cpu: i32,
    /// Wall clock: microseconds before each tick's deadline at which the loop stops sleeping
    /// and polls the clock (0: sleeps until the deadline). Costs that much CPU per tick.
    #[serde(default)]
    pub spin_us: u32,
}

/// The CPU the control loop is pinned to (-1: none), for the helper threads to keep off.
static LOOP_CPU: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(-1);

/// Reserves `cpu` for the control loop before any thread starts: the helper threads
/// ([`helper_thread`]) keep off it. -1 reserves none.
pub fn reserve_loop_cpu(cpu: i32) {
    LOOP_CPU.store(cpu, std::sync::atomic::Ordering::Relaxed);
}

/// Called first in every thread of the control process that is not the loop (log writer,
/// live view, policy intake, evaluation files): the default scheduler, whatever the thread
/// that started it had (a thread inherits `SCHED_FIFO`), and every allowed CPU but the loop's
/// (if the loop is pinned and another CPU is allowed). Best effort: a refusal leaves the
/// thread as it was.
pub fn helper_thread() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid sched_param for the calling thread.
    let _ = unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
    keep_off_loop_cpu();
}

/// Moves the calling thread to every CPU of the machine but the one [`reserve_loop_cpu`]
/// reserved, if one is and another CPU is there; threads it starts afterwards inherit the mask.
/// Best effort: a refusal leaves the thread as it was. Also the learner's first step, so that
/// its update threads keep off a loop pinned on the same machine.
pub fn keep_off_loop_cpu() {
    let cpu = LOOP_CPU.load(std::sync::atomic::Ordering::Relaxed);
    if cpu < 0 {
        return;
    }
    // Every CPU of the machine but the loop's (the thread that started this one may be pinned
    // to the loop's already); the kernel keeps the thread within the process's cpuset.
    // SAFETY: sysconf has no preconditions; cpu_set_t is plain data and CPU_SET stays within
    // it for indices below CPU_SETSIZE.
    unsafe {
        let n = libc::sysconf(libc::_SC_NPROCESSORS_CONF).clamp(1, libc::CPU_SETSIZE as i64);
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for c in (0..n as usize).filter(|&c| c != cpu as usize) {
            libc::CPU_SET(c, &mut set);
        }
        if libc::CPU_COUNT(&set) > 0 {
            let _ = libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set);
        }
    }
}

/// Applies `config` to the calling thread; returns one warning per setting the OS refused.
pub fn apply_realtime(config: &RealtimeConfig) -> Vec<String> {
    let mut warnings = Vec::new();
    let os_error = || std::io::Error::last_os_error();
    if config.lock_memory {
        // SAFETY: plain syscall with constant flags.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            warnings.push(format!(
                "mlockall refused ({}); memory may page-fault",
                os_error()
            ));
        }
    }
    if config.cpu >= 0 {
        // SAFETY: cpu_set_t is plain data; CPU_SET writes within it for cpu < CPU_SETSIZE.
        let ok = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_SET(config.cpu as usize, &mut set);
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
        };
        if !ok {
            warnings.push(format!(
                "pinning to CPU {} refused ({})",
                config.cpu,
                os_error()
            ));
        }
    }
    if config.fifo_priority > 0 {
        let param = libc::sched_param {
            sched_priority: config.fifo_priority,
        };
        // SAFETY: valid sched_param for the calling thread.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            warnings.push(format!(
                "SCHED_FIFO priority {} refused ({}); running with the default scheduler",
                config.fifo_priority,
                os_error()
            ));
        }
    }
    warnings
}

/// The robot's own clock (FCI): the robot sends one state per millisecond and the driver's
/// `read` waits for it, so sleeping here would only make the loop late. Deadlines still
/// advance by one period a tick, so a tick that ends after the next state was due counts as
/// missed, as on the wall clock.
pub struct RobotClock {
    start: libc::timespec,
}

impl RobotClock {
    /// A clock whose zero is now.
    pub fn start() -> Self {
        Self { start: monotonic() }
    }
}

impl Clock for RobotClock {
    fn now(&self) -> f64 {
        let t = monotonic();
        (t.tv_sec - self.start.tv_sec) as f64 + (t.tv_nsec - self.start.tv_nsec) as f64 * 1e-9
    }

    fn sleep_until(&mut self, _deadline: f64) {}

    fn is_wall(&self) -> bool {
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spinning_wall_clock_never_wakes_before_its_deadline() {
        for spin in [0.0, 200e-6, 0.01] {
            let mut clock = WallClock::with_spin(spin);
            let mut deadline = clock.now();
            for _ in 0..50 {
                deadline += 1e-3;
                clock.sleep_until(deadline);
                assert!(clock.now() >= deadline, "spin {spin}: woke early");
            }
            // A deadline already past returns at once, without sleeping to it.
            let before = clock.now();
            clock.sleep_until(before - 1.0);
            assert!(clock.now() >= before);
        }
    }
}
