//! MPI's world communicator through rsmpi (the `mpi` crate, on Open MPI or MPICH).

use crate::error::{Error, Result};
use mpi::collective::SystemOperation;
use mpi::traits::*;

pub struct World {
    /// Finalizes MPI when dropped, so it lives as long as the cluster.
    _universe: mpi::environment::Universe,
    world: mpi::topology::SimpleCommunicator,
}

impl World {
    pub fn initialize() -> Result<World> {
        let universe = mpi::initialize().ok_or_else(|| Error::InvalidArgument("MPI could not be initialized (or was initialized already)".into()))?;
        let world = universe.world();
        Ok(World { _universe: universe, world })
    }

    pub fn rank(&self) -> usize {
        self.world.rank() as usize
    }

    pub fn size(&self) -> usize {
        self.world.size() as usize
    }

    pub fn barrier(&self) {
        self.world.barrier();
    }

    pub fn sum_f32(&self, values: &mut [f32]) {
        let send = values.to_vec();
        self.world.all_reduce_into(&send[..], values, SystemOperation::sum());
    }

    pub fn sum_f64(&self, values: &mut [f64]) {
        let send = values.to_vec();
        self.world.all_reduce_into(&send[..], values, SystemOperation::sum());
    }

    pub fn max_f32(&self, values: &mut [f32]) {
        let send = values.to_vec();
        self.world.all_reduce_into(&send[..], values, SystemOperation::max());
    }

    pub fn abort(&self, code: i32) -> ! {
        self.world.abort(code)
    }
}
