//! The cell-centred phase-space grid.
//!
//! Every grid is stored as four axes in the user-visible C order
//! `(theta_h, theta_k, omega_h, omega_k)`. Angles are periodic on `[-pi, pi)` by default,
//! or *windows* `[lo, hi]` narrower than the circle ([`Grid::with_angle_window`]) whose
//! edges are outflow boundaries: mass that the flow carries across them leaves the domain
//! and is counted as an exit probability. Velocities are bounded intervals with zero-flux
//! walls. Cell `j` of an axis has centre
//! `lo + (j + 1/2) d`. A one-degree-of-freedom problem `(theta, omega)` is the same grid
//! with the knee axes reduced to a single dummy cell of unit width centred at 0, so the
//! operators need no second code path: advection along a one-cell axis and Chang–Cooper
//! along a one-cell axis are identities and are skipped.

use std::f64::consts::PI;

use crate::error::{FpError, Result};

/// One of the four phase-space axes, in storage order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    ThetaH = 0,
    ThetaK = 1,
    OmegaH = 2,
    OmegaK = 3,
}

/// Number of mechanical degrees of freedom.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Dofs {
    /// Single-link hip approximation: state `(theta, omega)`.
    One,
    /// Two-link swing leg: state `(theta_h, theta_k, omega_h, omega_k)`.
    Two,
}

/// A uniform cell-centred grid over the 4D phase space.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    /// Cells per axis, C order `(theta_h, theta_k, omega_h, omega_k)`.
    pub n: [usize; 4],
    /// Lower edge of each axis.
    pub lo: [f64; 4],
    /// Cell width of each axis.
    pub d: [f64; 4],
    pub dofs: Dofs,
    /// Whether each angle axis is the full periodic circle (`true`) or a window with
    /// outflow edges (`false`).
    pub periodic: [bool; 2],
    /// Shear of the knee-velocity coordinate: the last axis holds `v` with
    /// `omega_k = v + kshear * omega_h` (0 on every grid but a decorrelating moving frame,
    /// [`crate::frame`]).
    pub kshear: f64,
}

impl Grid {
    /// Two-DOF grid: full circles in both angles, `omega_h`, `omega_k` velocity ranges.
    pub fn two_dof(n: [usize; 4], omega_h: [f64; 2], omega_k: [f64; 2]) -> Result<Self> {
        for (i, &ni) in n.iter().enumerate() {
            if ni < 3 {
                return Err(FpError::config(
                    "grid.n",
                    format!("{n:?}"),
                    format!("at least 3 cells per axis (axis {i} has {ni})"),
                ));
            }
        }
        check_range("grid.omega_h", omega_h)?;
        check_range("grid.omega_k", omega_k)?;
        Ok(Grid {
            n,
            lo: [-PI, -PI, omega_h[0], omega_k[0]],
            d: [
                2.0 * PI / n[0] as f64,
                2.0 * PI / n[1] as f64,
                (omega_h[1] - omega_h[0]) / n[2] as f64,
                (omega_k[1] - omega_k[0]) / n[3] as f64,
            ],
            dofs: Dofs::Two,
            periodic: [true, true],
            kshear: 0.0,
        })
    }

    /// One-DOF grid `(theta, omega)`, stored as `[n_theta, 1, n_omega, 1]`.
    pub fn one_dof(n_theta: usize, n_omega: usize, omega: [f64; 2]) -> Result<Self> {
        if n_theta < 3 || n_omega < 3 {
            return Err(FpError::config(
                "grid.n",
                format!("[{n_theta}, {n_omega}]"),
                "at least 3 cells per axis",
            ));
        }
        check_range("grid.omega", omega)?;
        Ok(Grid {
            n: [n_theta, 1, n_omega, 1],
            lo: [-PI, -0.5, omega[0], -0.5],
            d: [
                2.0 * PI / n_theta as f64,
                1.0,
                (omega[1] - omega[0]) / n_omega as f64,
                1.0,
            ],
            dofs: Dofs::One,
            periodic: [true, true],
            kshear: 0.0,
        })
    }

    /// Restrict angle `axis` (`ThetaH` or `ThetaK`, an active axis) to the window
    /// `[lo, hi]` (rad) with the same number of cells, so the cells are
    /// `(hi - lo) / (2 pi)` times narrower. `key` names the configuration key in errors.
    pub fn with_angle_window(mut self, axis: Axis, range: [f64; 2], key: &str) -> Result<Self> {
        let a = axis as usize;
        assert!(a < 2, "with_angle_window: not an angle axis");
        check_range(key, range)?;
        if range[1] - range[0] > 2.0 * PI + 1e-12 || range[0] < -2.0 * PI || range[1] > 2.0 * PI {
            return Err(FpError::config(
                key,
                format!("[{}, {}]", range[0], range[1]),
                "a window [lo, hi] in radians no wider than 2 pi, inside [-2 pi, 2 pi]; \
                 leave the key out for the full periodic circle",
            ));
        }
        if self.n[a] < 2 {
            return Err(FpError::config(
                key,
                format!("{range:?}"),
                "an active angle axis",
            ));
        }
        self.lo[a] = range[0];
        self.d[a] = (range[1] - range[0]) / self.n[a] as f64;
        self.periodic[a] = false;
        Ok(self)
    }

    /// Total number of cells.
    pub fn cells(&self) -> usize {
        self.n.iter().product()
    }

    /// Cells in one `(omega_h, omega_k)` plane.
    pub fn plane_len(&self) -> usize {
        self.n[2] * self.n[3]
    }

    /// Number of `(omega_h, omega_k)` planes, i.e. angle cells.
    pub fn n_planes(&self) -> usize {
        self.n[0] * self.n[1]
    }

    /// Phase volume of one cell.
    pub fn dv(&self) -> f64 {
        self.d.iter().product()
    }

    /// Centre of cell `j` along `axis`.
    #[inline]
    pub fn centre(&self, axis: Axis, j: usize) -> f64 {
        let a = axis as usize;
        self.lo[a] + (j as f64 + 0.5) * self.d[a]
    }

    /// Position of face `f` (between cells `f-1` and `f`) along `axis`.
    #[inline]
    pub fn face(&self, axis: Axis, f: usize) -> f64 {
        let a = axis as usize;
        self.lo[a] + f as f64 * self.d[a]
    }

    /// Upper edge of `axis`.
    pub fn hi(&self, axis: Axis) -> f64 {
        let a = axis as usize;
        self.lo[a] + self.n[a] as f64 * self.d[a]
    }

    /// Cell centres along `axis`.
    pub fn centres(&self, axis: Axis) -> Vec<f64> {
        (0..self.n[axis as usize])
            .map(|j| self.centre(axis, j))
            .collect()
    }

    /// Flat C-order index of cell `(i0, i1, i2, i3)`.
    #[inline]
    pub fn index(&self, i: [usize; 4]) -> usize {
        ((i[0] * self.n[1] + i[1]) * self.n[2] + i[2]) * self.n[3] + i[3]
    }

    /// Whether an axis is a real axis (not the one-cell dummy of a 1-DOF grid).
    pub fn is_active(&self, axis: Axis) -> bool {
        self.n[axis as usize] > 1
    }

    /// Bytes the solver needs for this grid on `threads` threads: the density itself,
    /// per-thread tiles and plane workspaces, and the marginal accumulators. This is what
    /// [`check_memory`](Self::check_memory) compares against the machine's memory.
    pub fn memory_bytes(&self, threads: usize) -> u64 {
        let cells = self.cells() as u64;
        let density = 8 * cells;
        let b = crate::layout::BLOCK.map(|x| x as u64);
        // Angle-pass scratch (tile, ghosted copy, fluxes) and velocity-pass scratch
        // (planes of one angle block, coefficients, transposes) per thread.
        let tile = 8 * 3 * (self.n[0] as u64 + 4) * self.n[1] as u64 * b[2] * b[3];
        let plane = 8 * (b[0] * b[1] + 12) * (self.n[2] + 1) as u64 * (self.n[3] + 1) as u64;
        let marg = 8 * (self.n[0] * self.n[1] * 7) as u64;
        // The initial density is built in C order and copied into blocked order once,
        // and a full-density frame is copied back: two density-sized buffers at peak.
        2 * density + threads.max(1) as u64 * (tile + plane) + marg
    }

    /// Refuse a grid whose solver memory exceeds what the machine has available. Called
    /// by drivers before anything large is allocated.
    pub fn check_memory(&self, threads: usize) -> Result<()> {
        let need = self.memory_bytes(threads);
        if let Some(avail) = available_memory_bytes() {
            if need > avail {
                return Err(FpError::GridTooLarge {
                    cells: self.cells(),
                    bytes: need,
                    available: avail,
                });
            }
        }
        Ok(())
    }
}

fn check_range(key: &str, r: [f64; 2]) -> Result<()> {
    if !(r[0].is_finite() && r[1].is_finite()) || r[1] <= r[0] {
        return Err(FpError::config(
            key,
            format!("[{}, {}]", r[0], r[1]),
            "an interval [lo, hi] of finite numbers with lo < hi",
        ));
    }
    Ok(())
}

/// Memory available to this process, in bytes: the smallest of `MemAvailable` from
/// `/proc/meminfo` and the room left under the process's cgroup memory limit (v2
/// `memory.max - memory.current`, v1 `memory.limit_in_bytes - memory.usage_in_bytes`),
/// since in a container the cgroup limit is what kills the process.
/// `FPGAIT_MEMORY_LIMIT_BYTES` overrides both. `None` where nothing can be read (then no
/// limit is enforced).
pub fn available_memory_bytes() -> Option<u64> {
    if let Ok(v) = std::env::var("FPGAIT_MEMORY_LIMIT_BYTES") {
        return v.trim().parse().ok();
    }
    let meminfo = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|t| mem_available(&t));
    let cgroup = std::fs::read_to_string("/proc/self/cgroup")
        .ok()
        .and_then(|t| cgroup_room(&t, std::path::Path::new("/sys/fs/cgroup")));
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// `MemAvailable` of a `/proc/meminfo` text, in bytes.
fn mem_available(meminfo: &str) -> Option<u64> {
    let rest = meminfo
        .lines()
        .find_map(|l| l.strip_prefix("MemAvailable:"))?;
    let kb: u64 = rest.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kb * 1024)
}

/// The room under the cgroup memory limit of the process whose `/proc/self/cgroup` is
/// `cgroup`, with the cgroup filesystem mounted at `root`: v2 (`0::/path`, files
/// `root/path/memory.max` and `memory.current`) or v1 (a `memory` controller line, files
/// `root/memory/path/memory.limit_in_bytes` and `memory.usage_in_bytes`). `None` without
/// a limit (`max`, or v1's "unlimited" value near `u64::MAX`) or when the files cannot be
/// read.
pub fn cgroup_room(cgroup: &str, root: &std::path::Path) -> Option<u64> {
    let read = |p: std::path::PathBuf| -> Option<u64> {
        std::fs::read_to_string(p).ok()?.trim().parse().ok()
    };
    for line in cgroup.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, ctrl, path) = (parts.next()?, parts.next()?, parts.next()?);
        let rel = path.trim_start_matches('/');
        if ctrl.is_empty() {
            // v2 (or the v2 line of a hybrid setup): "max" or no file means no limit here.
            let dir = root.join(rel);
            if let Some(limit) = read(dir.join("memory.max")) {
                let used = read(dir.join("memory.current")).unwrap_or(0);
                return Some(limit.saturating_sub(used));
            }
            continue;
        }
        if ctrl.split(',').any(|c| c == "memory") {
            let dir = root.join("memory").join(rel);
            let limit = read(dir.join("memory.limit_in_bytes"))?;
            if limit >= 1 << 60 {
                return None;
            }
            let used = read(dir.join("memory.usage_in_bytes")).unwrap_or(0);
            return Some(limit.saturating_sub(used));
        }
    }
    None
}

/// Wrap an angle to `[-pi, pi)`: `y = ((x + pi) mod 2 pi) - pi` with the Euclidean
/// remainder (`f64::rem_euclid`), and `y = pi` (reached by rounding) taken as `-pi`.
///
/// Within a turn either side (`-3 pi < x < 3 pi`, every state a step reaches) the
/// remainder is formed without the library's `fmod`, bitwise as `rem_euclid` forms it:
/// for `v = x + pi` in `[2 pi, 4 pi)`, `fmod` returns `v - 2 pi`, which the subtraction
/// gives exactly (Sterbenz's lemma: `v / 2 <= 2 pi <= 2 v`); in `[0, 2 pi)` it returns
/// `v`, and in `(-2 pi, 0)` it returns `v`, to which `rem_euclid` adds `2 pi`. Other
/// values (and NaN) take `rem_euclid` itself. A loop that wraps then has no call in it
/// (a call spills every floating-point register and keeps the loop scalar).
#[inline]
pub fn wrap_angle(x: f64) -> f64 {
    const TAU: f64 = 2.0 * PI;
    let v = x + PI;
    let r = if (v > -TAU) & (v < 2.0 * TAU) {
        let r = if v >= TAU { v - TAU } else { v };
        if r < 0.0 {
            r + TAU
        } else {
            r
        }
    } else {
        v.rem_euclid(TAU)
    };
    let y = r - PI;
    if y >= PI {
        -PI
    } else {
        y
    }
}

/// A zeroed buffer of `len` values for the density or another array a step streams (the
/// kept Chang–Cooper factorizations). On Linux the whole 2 MiB pages inside a buffer of
/// 4 MiB or more are advised as huge pages (`madvise(MADV_HUGEPAGE)`): a step walks
/// hundreds of MB, which on 4 KiB pages is a TLB miss per 64 cache lines at best, and the
/// angle pass reads the density with a stride of one velocity plane.
pub fn alloc_density(len: usize) -> Vec<f64> {
    let v = vec![0.0f64; len];
    advise_huge_inside(&v);
    v
}

/// Advise the whole huge pages inside `v` as huge pages ([`alloc_density`]); only pages
/// not yet touched can become huge ones, so call it on a fresh zeroed buffer.
pub(crate) fn advise_huge_inside<T>(v: &[T]) {
    let bytes = std::mem::size_of_val(v);
    if bytes >= 2 * HUGE_PAGE {
        let start = (v.as_ptr() as usize).div_ceil(HUGE_PAGE) * HUGE_PAGE;
        let end = (v.as_ptr() as usize + bytes) / HUGE_PAGE * HUGE_PAGE;
        // SAFETY: the range lies inside `v`'s allocation.
        unsafe { advise_huge(start, end.saturating_sub(start)) };
    }
}

/// The huge page size [`alloc_density`] and [`PageBuf`] align to (x86-64's 2 MiB).
const HUGE_PAGE: usize = 1 << 21;

/// Advise the `bytes` at `start` (a multiple of [`HUGE_PAGE`]) as huge pages, on Linux;
/// elsewhere, and where the kernel declines, nothing happens.
///
/// # Safety
/// The range must lie inside one live allocation. The advice changes no data.
unsafe fn advise_huge(start: usize, bytes: usize) {
    #[cfg(target_os = "linux")]
    if bytes > 0 {
        libc::madvise(start as *mut libc::c_void, bytes, libc::MADV_HUGEPAGE);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = (start, bytes);
}

/// A pass task's scratch (the angle pass's block tile, 1 MiB at 64^4, and the velocity
/// pass's planes) whose values start on a huge page boundary, advised as huge pages: the
/// angle pass walks its tile with a stride of one `theta_h` row (16 KiB at 64^4), so on
/// 4 KiB pages every row of a strip is another TLB entry. Dereferences to its values.
#[derive(Debug, Default)]
pub(crate) struct PageBuf {
    raw: Vec<f64>,
    off: usize,
    len: usize,
}

impl PageBuf {
    /// Make it `len` values long: new values are zero, kept ones keep their values.
    pub(crate) fn resize(&mut self, len: usize) {
        if self.off + len > self.raw.len() {
            // Room to align the start and to round the advised range up to whole pages;
            // the pages outside the values are never touched, so never backed.
            let mut raw = vec![0.0f64; len + 2 * HUGE_PAGE / std::mem::size_of::<f64>()];
            let base = raw.as_ptr() as usize;
            let start = base.div_ceil(HUGE_PAGE) * HUGE_PAGE;
            let bytes = (len * std::mem::size_of::<f64>()).div_ceil(HUGE_PAGE) * HUGE_PAGE;
            // SAFETY: `start - base < HUGE_PAGE` and `bytes < len * 8 + HUGE_PAGE`, so the
            // range ends inside `raw`.
            unsafe { advise_huge(start, bytes) };
            let kept = self.len.min(len);
            let off = (start - base) / std::mem::size_of::<f64>();
            raw[off..off + kept].copy_from_slice(&self.raw[self.off..self.off + kept]);
            self.raw = raw;
            self.off = off;
        } else if len > self.len {
            self.raw[self.off + self.len..self.off + len].fill(0.0);
        }
        self.len = len;
    }
}

impl std::ops::Deref for PageBuf {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        &self.raw[self.off..self.off + self.len]
    }
}

impl std::ops::DerefMut for PageBuf {
    fn deref_mut(&mut self) -> &mut [f64] {
        &mut self.raw[self.off..self.off + self.len]
    }
}

#[cfg(test)]
mod tests {
    use super::{cgroup_room, wrap_angle, PageBuf, HUGE_PAGE};
    use std::f64::consts::PI;

    /// A `PageBuf` starts its values on a huge page, keeps them when it grows or shrinks,
    /// and zeroes the values it adds.
    #[test]
    fn page_buf_is_aligned_and_keeps_its_values() {
        let mut b = PageBuf::default();
        b.resize(1000);
        assert_eq!(b.as_ptr() as usize % HUGE_PAGE, 0);
        assert!(b.iter().all(|&v| v == 0.0));
        for (i, v) in b.iter_mut().enumerate() {
            *v = i as f64;
        }
        b.resize(300_000);
        assert_eq!(b.len(), 300_000);
        assert_eq!(b.as_ptr() as usize % HUGE_PAGE, 0);
        assert!((0..1000).all(|i| b[i] == i as f64));
        assert!(b[1000..].iter().all(|&v| v == 0.0));
        b[299_999] = 7.0;
        b.resize(10);
        b.resize(20);
        assert!((0..10).all(|i| b[i] == i as f64));
        assert!(b[10..].iter().all(|&v| v == 0.0));
    }

    /// The definition: the Euclidean remainder by the library, `pi` taken as `-pi`.
    fn wrap_by_rem_euclid(x: f64) -> f64 {
        let y = (x + PI).rem_euclid(2.0 * PI) - PI;
        if y >= PI {
            -PI
        } else {
            y
        }
    }

    /// `wrap_angle` is bitwise its definition: at and beside the edges of its fast
    /// range and of `[-pi, pi)` (each nudged by a few ulps), at multiples of `pi`, on a
    /// dense sweep over `[-5 pi, 5 pi]`, and at NaN, infinities, zeros and huge values.
    #[test]
    fn wrap_angle_is_the_euclidean_remainder_bitwise() {
        let mut xs = vec![
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1e300,
            -1e300,
        ];
        for k in -6..=6 {
            let c = k as f64 * PI;
            let mut up = c;
            let mut down = c;
            for _ in 0..8 {
                xs.extend([up, down]);
                up = up.next_up();
                down = down.next_down();
            }
        }
        let n = 2_000_001;
        xs.extend((0..n).map(|i| -5.0 * PI + 10.0 * PI * i as f64 / (n - 1) as f64));
        for x in xs {
            let (a, b) = (wrap_angle(x), wrap_by_rem_euclid(x));
            assert_eq!(a.to_bits(), b.to_bits(), "x = {x:e}: {a:e} vs {b:e}");
            assert!(a.is_nan() || (-PI..PI).contains(&a), "x = {x:e}: {a:e}");
        }
    }

    fn write(dir: &std::path::Path, file: &str, text: &str) {
        std::fs::create_dir_all(dir).unwrap();
        std::fs::write(dir.join(file), text).unwrap();
    }

    /// The room under a cgroup limit, v2 and v1, from a fake cgroup filesystem.
    #[test]
    fn cgroup_limits_v1_and_v2() {
        let root = std::env::temp_dir().join(format!("fpgait-cgroup-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let v2 = root.join("job");
        write(&v2, "memory.max", "1073741824\n");
        write(&v2, "memory.current", "73741824\n");
        assert_eq!(cgroup_room("0::/job\n", &root), Some(1_000_000_000));
        write(&v2, "memory.max", "max\n");
        assert_eq!(cgroup_room("0::/job\n", &root), None);
        let v1 = root.join("memory").join("docker").join("abc");
        write(&v1, "memory.limit_in_bytes", "536870912\n");
        write(&v1, "memory.usage_in_bytes", "36870912\n");
        let text = "12:cpu,cpuacct:/docker/abc\n4:memory:/docker/abc\n";
        assert_eq!(cgroup_room(text, &root), Some(500_000_000));
        write(&v1, "memory.limit_in_bytes", "9223372036854771712\n");
        assert_eq!(cgroup_room(text, &root), None);
        std::fs::remove_dir_all(&root).unwrap();
    }
}
