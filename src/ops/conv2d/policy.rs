//! What the choice of kernels knows of a device: its class (the limits and subgroup
//! features that decide which kernels can run a shape at all) and the policy of that
//! class (the measured thresholds that decide which of them pays).

use crate::kernels::ids;
use crate::vk::DeviceInfo;

/// Lanes of a cluster of the subgroup kernels (`LANES` in kernels/conv2d_sg.comp).
pub(super) const SG_LANES: usize = 8;

/// The part of a device's description that the conv plans depend on, and so the part of
/// their cache key: two devices of one class get the same plans.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct DeviceClass {
    pub subgroup_size: u32,
    /// Subgroups with the basic operations and shuffles (the subgroup kernels need both).
    pub subgroup_shuffles: bool,
    pub max_shared_memory_bytes: u32,
    pub max_storage_buffer_range: u64,
    pub max_texel_buffer_elements: u64,
    /// A CPU device (lavapipe): the threads of a few cores, not a GPU's many lanes.
    pub cpu: bool,
    pub policy: Policy,
}

impl DeviceClass {
    pub fn of(info: &DeviceInfo) -> DeviceClass {
        use ash::vk::SubgroupFeatureFlags as F;
        let cpu = info.device_type == ash::vk::PhysicalDeviceType::CPU;
        DeviceClass {
            subgroup_size: info.subgroup_size,
            subgroup_shuffles: info.subgroup_operations.contains(F::BASIC | F::SHUFFLE),
            max_shared_memory_bytes: info.max_shared_memory_bytes,
            max_storage_buffer_range: info.max_storage_buffer_range,
            max_texel_buffer_elements: info.max_texel_buffer_elements,
            cpu,
            policy: if cpu { Policy::LAVAPIPE } else { Policy::GPU },
        }
    }

    /// The subgroup kernels' `SUBGROUP_IS_CLUSTER` specialization constant: the cluster
    /// size where the device's subgroups are exactly one cluster (the shuffles then read
    /// constant lanes), 0 otherwise.
    pub(super) fn cluster_is_subgroup(&self) -> usize {
        if self.subgroup_size as usize == SG_LANES { SG_LANES } else { 0 }
    }

    /// Whether the device runs the subgroup kernels correctly: shuffles, and a subgroup
    /// size that is a multiple of the cluster (8) and divides the workgroup (64).
    pub(super) fn subgroup_usable(&self) -> bool {
        let size = self.subgroup_size as usize;
        let wg = ids::CONV2D_SG_P8C2_NOBIAS.info().workgroup_size[0] as usize;
        self.subgroup_shuffles && size >= SG_LANES && size.is_multiple_of(SG_LANES) && wg.is_multiple_of(size)
    }
}

impl std::fmt::Display for DeviceClass {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} device, subgroups of {}{}, {} KiB shared memory, storage bindings up to {} MiB, texel views up to {} elements ({} policy)",
            if self.cpu { "CPU" } else { "GPU" },
            self.subgroup_size,
            if self.subgroup_shuffles { " with shuffles" } else { " without shuffles" },
            self.max_shared_memory_bytes / 1024,
            self.max_storage_buffer_range >> 20,
            self.max_texel_buffer_elements,
            self.policy.name
        )
    }
}

/// The thresholds that choose between kernels that can all run a shape, as measured on
/// one class of device: where Winograd pays, where a strided 1×1 runs as a subsample and
/// a stride-1 one, how many workgroups keep the device busy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Policy {
    pub name: &'static str,
    /// Output channels a group needs for the two-row and the 1×1 kernel (they halve the
    /// loads per multiply-add; measured on lavapipe, `mvrefine bench conv2d`).
    pub tiled_cout_min: usize,
    /// Winograd pays where a group's channel pairs per channel, C_in·C_out / (C_in +
    /// C_out), reach this: it saves most of the multiply-adds per pair of input and
    /// output channels, and costs its transforms per tile and channel. Measured on
    /// lavapipe (`mvrefine bench convs --pass forward,grad-input`, alternated with the
    /// two-row kernel): with F(2×2) alone 1.07–3.5× at 28 or more, 0.4–1.05× below; with
    /// F(4×4) on the larger images, lowering the bound from 28 to 12 gained 1.15–1.20× on
    /// 48→48 @96×288 (24 pairs a channel), 1.19–1.25× on 64→32 (21.3), 1.43–1.52× on
    /// 128→32 (25.6), and 0.94–1.26× on 32→32 (16): so 20.
    pub winograd_pairs_per_channel: usize,
    /// Output channels a group needs for the grad weight to run as Winograd (besides the
    /// pairs). Measured on lavapipe (`mvrefine bench convs --pass grad-weight`, four
    /// alternating pairs with the subgroup kernel, each corrected by the convs neither
    /// changes; medians): 1.05–1.59× on every paper conv with 48 or more (64→64 @24×72
    /// 1.31, 256→256 @6×18 1.18, 256→256 @12×36 1.59, 48→48 @96×288 1.13), but
    /// 0.55–0.85× on the attention scorer's 64, 128 and 256 → 32 (16 images; 512→32
    /// 1.19), whose direct kernel fills its 32-channel tiles exactly.
    pub winograd_grad_weight_cout_min: usize,
    /// Output channels a group needs for a strided 1×1 conv that the 1×1 kernel cannot
    /// read strided itself to run as a subsample and the 1×1 kernel: the copy costs per
    /// input element, the conv per element and output channel. Measured on the paper's
    /// stride-2 shortcuts (`mvrefine bench convs --pass forward,grad-input`, four
    /// alternating pairs against the two-row kernel): forward 16→32 0.65×, 32→64 0.85×,
    /// 64→128 1.79×, 128→256 2.17×.
    pub subsample_cout_min_forward: usize,
    /// The same for the grad input (the 1×1 kernel's grad input, then a scatter): 0.47×,
    /// 0.43×, 0.63×, 1.23× on those shortcuts.
    pub subsample_cout_min_grad_input: usize,
    /// The same for the grad weight over the subsampled input, against the subgroup
    /// grad-weight kernel reading x strided (`mvrefine bench convs --pass grad-weight`,
    /// two sets of three alternating pairs): 16→32 @96×288 0.35×, 32→64 @48×144 0.55×,
    /// 64→128 @24×72 1.25× and 0.63× (noise), 128→256 @12×36 2.3× and 1.4× (the
    /// subsample's stores cost per input pixel, the product per pixel and output channel).
    pub subsample_cout_min_grad_weight: usize,
    /// Clusters (of 8 lanes) a subgroup grad-weight launch aims for, splitting the output
    /// rows into chunks where the blocks alone are fewer: both lavapipe threads stay busy
    /// to the end, while chunks stay long enough to amortise storing their partial sums
    /// (256 made the stride-2 case 33 → 23 GFLOP/s at 96 accumulators).
    pub grad_weight_clusters: usize,
    /// Workgroups a to-one grad weight aims for (input-channel blocks × chunks of the
    /// pixels), so that both lavapipe threads stay busy to the end.
    pub to_one_grad_weight_workgroups: usize,
}

impl Policy {
    /// Measured on lavapipe (Mesa 22.3, 2 threads), as each field says.
    pub const LAVAPIPE: Policy = Policy {
        name: "lavapipe",
        tiled_cout_min: 2 * SG_LANES,
        winograd_pairs_per_channel: 20,
        winograd_grad_weight_cout_min: 48,
        subsample_cout_min_forward: 128,
        subsample_cout_min_grad_input: 256,
        subsample_cout_min_grad_weight: 256,
        grad_weight_clusters: 128,
        to_one_grad_weight_workgroups: 64,
    };

    /// GPUs: not measured yet, so lavapipe's thresholds under their own name; a GPU's
    /// measurements belong here (its occupancy targets above all: it has far more than
    /// two threads to keep busy).
    pub const GPU: Policy = Policy { name: "gpu (lavapipe's thresholds, not yet measured)", ..Policy::LAVAPIPE };
}
