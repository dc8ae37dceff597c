//! Per-kernel timing from timestamp queries (`MVREFINE_PROFILE=1`): the recorder writes
//! a timestamp before and after each dispatch; when the submission finishes, the
//! differences are added to this table.

use std::collections::BTreeMap;
use std::fmt::Write as _;

#[derive(Default)]
pub(crate) struct ProfileTable {
    /// kernel name -> (calls, total nanoseconds)
    rows: BTreeMap<&'static str, (u64, f64)>,
    /// phase (`Recorder::set_phase`) -> (calls, total nanoseconds), until taken
    phases: BTreeMap<&'static str, (u64, f64)>,
    /// kernel name -> (calls, total nanoseconds), until taken
    recent: BTreeMap<&'static str, (u64, f64)>,
}

impl ProfileTable {
    pub fn add(&mut self, kernel: &'static str, phase: &'static str, nanoseconds: f64) {
        for row in [self.rows.entry(kernel).or_default(), self.phases.entry(phase).or_default(), self.recent.entry(kernel).or_default()] {
            row.0 += 1;
            row.1 += nanoseconds;
        }
    }

    /// The per-phase totals since the last call: (phase, dispatches, nanoseconds).
    pub fn take_phases(&mut self) -> Vec<(&'static str, u64, f64)> {
        std::mem::take(&mut self.phases).into_iter().map(|(p, (calls, ns))| (p, calls, ns)).collect()
    }

    /// The per-kernel totals since the last call: (kernel, dispatches, nanoseconds).
    pub fn take_kernels(&mut self) -> Vec<(&'static str, u64, f64)> {
        std::mem::take(&mut self.recent).into_iter().map(|(k, (calls, ns))| (k, calls, ns)).collect()
    }

    pub fn report(&self) -> String {
        let total: f64 = self.rows.values().map(|r| r.1).sum();
        let mut rows: Vec<_> = self.rows.iter().collect();
        rows.sort_by(|a, b| b.1 .1.total_cmp(&a.1 .1));
        let mut s = String::from("profile (device timestamps around each dispatch)\n");
        let _ = writeln!(s, "{:<32} {:>8} {:>12} {:>7}", "kernel", "calls", "total ms", "share");
        for (name, (calls, ns)) in rows {
            let share = if total > 0.0 { 100.0 * ns / total } else { 0.0 };
            let _ = writeln!(s, "{name:<32} {calls:>8} {:>12.3} {share:>6.1}%", ns * 1e-6);
        }
        let _ = write!(s, "{:<32} {:>8} {:>12.3} {:>6.1}%", "total", self.rows.values().map(|r| r.0).sum::<u64>(), total * 1e-6, 100.0);
        s
    }
}
