//! One process of a job, or one rank of an MPI job (`mpirun -np N mvrefine …`, built
//! with the cargo feature `mpi`; docs/cluster.md).
//!
//! A [`Cluster`] says which rank this process is and how many there are, and carries
//! the few collectives the commands use: a barrier, sums and maxima of f32/f64 buffers
//! (in place, every rank gets the result) and an abort that ends every rank. Without
//! MPI (the default build, or a plain launch) it is a job of one rank, whose
//! collectives do nothing, so the commands run one code path.

#[cfg(feature = "mpi")]
mod mpi_world;

use crate::error::{Error, Result};
use std::ops::Range;

/// This process's place in the job.
pub struct Cluster {
    rank: usize,
    size: usize,
    #[cfg(feature = "mpi")]
    world: Option<mpi_world::World>,
}

/// The rank and size an MPI launcher gave this process, from its environment (Open
/// MPI's mpirun; MPICH's Hydra and srun's PMI): `None` when not launched by one.
/// (Not Slurm's `SLURM_NTASKS`: a batch script sees it without being a rank.)
fn launched_as() -> Option<(usize, usize)> {
    [("OMPI_COMM_WORLD_RANK", "OMPI_COMM_WORLD_SIZE"), ("PMI_RANK", "PMI_SIZE")]
        .iter()
        .find_map(|(rank, size)| Some((env_count(rank)?, env_count(size)?)))
}

/// The environment variable `name` as a count, where it is one.
fn env_count(name: &str) -> Option<usize> {
    std::env::var(name).ok().and_then(|v| v.trim().parse::<usize>().ok())
}

/// The rank of this process among those of its job on the same machine, where a
/// launcher says so: it picks the Vulkan device (`MVREFINE_DEVICE` still wins).
pub fn local_rank() -> Option<usize> {
    ["OMPI_COMM_WORLD_LOCAL_RANK", "MPI_LOCALRANKID", "SLURM_LOCALID"].iter().find_map(|name| env_count(name))
}

/// The device options of the environment ([`vk::Options::from_env`]) with this
/// process's local rank, so that the ranks of a job on one node spread over its devices.
pub fn device_options() -> crate::vk::Options {
    crate::vk::Options { local_rank: local_rank(), ..crate::vk::Options::from_env() }
}

impl Cluster {
    /// A job of one process.
    pub fn single() -> Cluster {
        Cluster {
            rank: 0,
            size: 1,
            #[cfg(feature = "mpi")]
            world: None,
        }
    }

    /// The job this process belongs to: MPI's world where a launcher started this
    /// process (and the build has MPI), else a job of one. A launch of several ranks
    /// of a build without MPI is an error: each rank would run the whole job.
    pub fn from_env() -> Result<Cluster> {
        let launched = launched_as();
        #[cfg(feature = "mpi")]
        if launched.is_some() {
            let world = mpi_world::World::initialize()?;
            return Ok(Cluster { rank: world.rank(), size: world.size(), world: Some(world) });
        }
        match launched {
            Some((rank, size)) if size > 1 => Err(Error::InvalidArgument(format!(
                "started as rank {rank} of {size} by an MPI launcher, but this mvrefine was built without MPI: build it with `cargo build --release --features mpi` (tools/setup --mpi installs Open MPI; docs/cluster.md)"
            ))),
            _ => Ok(Cluster::single()),
        }
    }

    pub fn rank(&self) -> usize {
        self.rank
    }

    pub fn size(&self) -> usize {
        self.size
    }

    /// Rank 0: the one that writes shared files and shows progress.
    pub fn is_root(&self) -> bool {
        self.rank == 0
    }

    /// "rank R of N" for messages (empty in a job of one).
    pub fn describe(&self) -> String {
        if self.size == 1 { String::new() } else { format!("rank {} of {}", self.rank, self.size) }
    }

    /// This rank's part of `n` items: contiguous, in order, the first `n % size` ranks
    /// one item more than the others (empty where `n < size` leaves none).
    pub fn share(&self, n: usize) -> Range<usize> {
        let (base, extra) = (n / self.size, n % self.size);
        let start = self.rank * base + self.rank.min(extra);
        start..start + base + usize::from(self.rank < extra)
    }

    /// Whether this rank handles location `location` of a sharded render or refine
    /// (round robin, so that every rank gets near and far parts of a trajectory).
    pub fn owns_location(&self, location: usize) -> bool {
        location % self.size == self.rank
    }

    /// Waits until every rank gets here.
    pub fn barrier(&self) {
        #[cfg(feature = "mpi")]
        if let Some(world) = &self.world {
            world.barrier();
        }
    }

    /// Element-wise sum over the ranks, in place on every rank: one collective call
    /// for the whole buffer.
    pub fn sum_f32(&self, values: &mut [f32]) {
        #[cfg(feature = "mpi")]
        if let Some(world) = &self.world {
            world.sum_f32(values);
        }
        let _ = values;
    }

    /// Element-wise sum over the ranks of f64 values, in place on every rank.
    pub fn sum_f64(&self, values: &mut [f64]) {
        #[cfg(feature = "mpi")]
        if let Some(world) = &self.world {
            world.sum_f64(values);
        }
        let _ = values;
    }

    /// Element-wise maximum over the ranks, in place on every rank.
    pub fn max_f32(&self, values: &mut [f32]) {
        #[cfg(feature = "mpi")]
        if let Some(world) = &self.world {
            world.max_f32(values);
        }
        let _ = values;
    }

    /// Ends every rank of the job with `code` (MPI_Abort); in a job of one, this process.
    pub fn abort(&self, code: i32) -> ! {
        #[cfg(feature = "mpi")]
        if let Some(world) = &self.world {
            world.abort(code);
        }
        std::process::exit(code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn of(rank: usize, size: usize) -> Cluster {
        Cluster { rank, size, ..Cluster::single() }
    }

    #[test]
    fn shares_cover_every_item_once_in_order() {
        for size in 1..6 {
            for n in 0..20 {
                let ranges: Vec<Range<usize>> = (0..size).map(|r| of(r, size).share(n)).collect();
                assert_eq!(ranges[0].start, 0);
                assert_eq!(ranges[size - 1].end, n);
                for pair in ranges.windows(2) {
                    assert_eq!(pair[0].end, pair[1].start, "{n} items over {size} ranks: {ranges:?}");
                }
                let lens: Vec<usize> = ranges.iter().map(|r| r.len()).collect();
                assert!(lens.iter().max().unwrap() - lens.iter().min().unwrap() <= 1, "{lens:?}");
            }
        }
    }

    #[test]
    fn locations_go_round_robin() {
        let owners: Vec<usize> = (0..7).map(|l| (0..3).find(|&r| of(r, 3).owns_location(l)).unwrap()).collect();
        assert_eq!(owners, [0, 1, 2, 0, 1, 2, 0]);
    }

    #[test]
    fn a_job_of_one_keeps_its_values() {
        let c = Cluster::single();
        let mut v = [1.5f32, -2.0];
        c.sum_f32(&mut v);
        c.max_f32(&mut v);
        assert_eq!(v, [1.5, -2.0]);
        assert_eq!(c.describe(), "");
    }
}
