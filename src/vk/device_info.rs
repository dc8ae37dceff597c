//! What the engine knows about a physical device: identity, the limits kernels are
//! sized by, and the optional features it enables where present. Also the rule that
//! picks a device.

use ash::vk;
use std::ffi::CStr;
use std::fmt::Write as _;

/// The limits and features of one physical device that the engine uses.
#[derive(Clone, Debug)]
pub struct DeviceInfo {
    /// Position in the loader's enumeration (what `MVREFINE_DEVICE=<index>` names).
    pub index: usize,
    pub name: String,
    pub device_type: vk::PhysicalDeviceType,
    pub api_version: u32,
    pub driver_name: String,
    pub driver_info: String,
    pub vendor_id: u32,
    pub device_id: u32,
    pub device_uuid: [u8; 16],
    pub driver_uuid: [u8; 16],
    pub compute_queue_family: Option<u32>,
    pub subgroup_size: u32,
    pub subgroup_operations: vk::SubgroupFeatureFlags,
    pub max_shared_memory_bytes: u32,
    pub max_storage_buffer_range: u64,
    /// Bytes a uniform-buffer binding may cover (`maxUniformBufferRange`, at least 16 KiB).
    pub max_uniform_buffer_range: u64,
    /// Elements a texel-buffer view may hold (`maxTexelBufferElements`).
    pub max_texel_buffer_elements: u64,
    pub max_push_constants_size: u32,
    pub max_workgroup_invocations: u32,
    pub max_workgroup_size: [u32; 3],
    pub max_workgroup_count: [u32; 3],
    pub float32_atomic_add: bool,
    pub int64_atomics: bool,
    pub shader_int64: bool,
    /// Nanoseconds per timestamp tick, where the compute queue supports timestamps.
    pub timestamp_period_ns: Option<f32>,
    pub timestamp_valid_bits: u32,
    pub push_descriptors: bool,
}

impl DeviceInfo {
    /// Reads everything the engine uses from the instance.
    pub(crate) fn query(instance: &ash::Instance, physical: vk::PhysicalDevice, index: usize) -> DeviceInfo {
        // SAFETY: `physical` comes from this instance's enumeration; every struct
        // chained below outlives the call.
        unsafe {
            let mut subgroup = vk::PhysicalDeviceSubgroupProperties::default();
            let mut ids = vk::PhysicalDeviceIDProperties::default();
            let mut driver = vk::PhysicalDeviceDriverProperties::default();
            let mut props2 = vk::PhysicalDeviceProperties2::default()
                .push_next(&mut subgroup)
                .push_next(&mut ids)
                .push_next(&mut driver);
            instance.get_physical_device_properties2(physical, &mut props2);
            let props = props2.properties;

            let extensions = instance.enumerate_device_extension_properties(physical).unwrap_or_default();
            let has_extension = |name: &CStr| extensions.iter().any(|e| e.extension_name_as_c_str() == Ok(name));
            let float_atomics_ext = has_extension(ash::ext::shader_atomic_float::NAME);

            let mut v12 = vk::PhysicalDeviceVulkan12Features::default();
            let mut atomic_float = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
            let mut features2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut v12);
            if float_atomics_ext {
                features2 = features2.push_next(&mut atomic_float);
            }
            instance.get_physical_device_features2(physical, &mut features2);
            let core = features2.features;

            let families = instance.get_physical_device_queue_family_properties(physical);
            let compute = families.iter().position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE));
            let timestamp_valid_bits = compute.map(|i| families[i].timestamp_valid_bits).unwrap_or(0);
            let timestamps = props.limits.timestamp_compute_and_graphics == vk::TRUE || timestamp_valid_bits > 0;

            DeviceInfo {
                index,
                name: c_chars(&props.device_name),
                device_type: props.device_type,
                api_version: props.api_version,
                driver_name: c_chars(&driver.driver_name),
                driver_info: c_chars(&driver.driver_info),
                vendor_id: props.vendor_id,
                device_id: props.device_id,
                device_uuid: ids.device_uuid,
                driver_uuid: ids.driver_uuid,
                compute_queue_family: compute.map(|i| i as u32),
                subgroup_size: subgroup.subgroup_size,
                subgroup_operations: subgroup.supported_operations,
                max_shared_memory_bytes: props.limits.max_compute_shared_memory_size,
                max_storage_buffer_range: u64::from(props.limits.max_storage_buffer_range),
                max_uniform_buffer_range: u64::from(props.limits.max_uniform_buffer_range),
                max_texel_buffer_elements: u64::from(props.limits.max_texel_buffer_elements),
                max_push_constants_size: props.limits.max_push_constants_size,
                max_workgroup_invocations: props.limits.max_compute_work_group_invocations,
                max_workgroup_size: props.limits.max_compute_work_group_size,
                max_workgroup_count: props.limits.max_compute_work_group_count,
                float32_atomic_add: float_atomics_ext && atomic_float.shader_buffer_float32_atomic_add == vk::TRUE,
                int64_atomics: v12.shader_buffer_int64_atomics == vk::TRUE,
                shader_int64: core.shader_int64 == vk::TRUE,
                timestamp_period_ns: (timestamps && timestamp_valid_bits > 0).then_some(props.limits.timestamp_period),
                timestamp_valid_bits,
                push_descriptors: has_extension(ash::khr::push_descriptor::NAME),
            }
        }
    }

    /// A device the engine can run on: Vulkan 1.2 or newer, with a compute queue.
    pub fn usable(&self) -> bool {
        let (major, minor) = (vk::api_version_major(self.api_version), vk::api_version_minor(self.api_version));
        (major > 1 || (major == 1 && minor >= 2)) && self.compute_queue_family.is_some()
    }

    /// Lower is preferred: discrete > integrated > virtual > CPU > other.
    pub fn preference(&self) -> u32 {
        match self.device_type {
            vk::PhysicalDeviceType::DISCRETE_GPU => 0,
            vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
            vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
            vk::PhysicalDeviceType::CPU => 3,
            _ => 4,
        }
    }

    pub fn type_name(&self) -> &'static str {
        match self.device_type {
            vk::PhysicalDeviceType::DISCRETE_GPU => "discrete GPU",
            vk::PhysicalDeviceType::INTEGRATED_GPU => "integrated GPU",
            vk::PhysicalDeviceType::VIRTUAL_GPU => "virtual GPU",
            vk::PhysicalDeviceType::CPU => "CPU",
            _ => "other",
        }
    }

    pub fn api_version_string(&self) -> String {
        let v = self.api_version;
        format!("{}.{}.{}", vk::api_version_major(v), vk::api_version_minor(v), vk::api_version_patch(v))
    }

    /// The driver and its version, e.g. `llvmpipe Mesa 25.0.7 (LLVM 15.0.6)`: what every
    /// benchmark's header and JSON name, since lavapipe's speed differs by Mesa release.
    pub fn driver_line(&self) -> String {
        format!("{} {}", self.driver_name, self.driver_info)
    }

    /// One line: index, name, type, API version, driver.
    pub fn summary(&self) -> String {
        format!(
            "[{}] {} ({}, Vulkan {}, driver {} {}){}",
            self.index,
            self.name,
            self.type_name(),
            self.api_version_string(),
            self.driver_name,
            self.driver_info,
            if self.usable() { "" } else { " — not usable: needs Vulkan 1.2 and a compute queue" }
        )
    }

    /// The limits and features the engine uses, one per line, for `mvrefine info`.
    pub fn limits_report(&self) -> String {
        let yes_no = |b: bool| if b { "yes" } else { "no" };
        let mut s = String::new();
        let _ = writeln!(s, "  driver                     {}", self.driver_line());
        let _ = writeln!(s, "  subgroup size              {}", self.subgroup_size);
        let _ = writeln!(s, "  subgroup operations        {}", subgroup_ops_names(self.subgroup_operations));
        let _ = writeln!(s, "  shared memory              {} KiB", self.max_shared_memory_bytes / 1024);
        let _ = writeln!(s, "  max storage-buffer range   {} MiB ({} bytes)", self.max_storage_buffer_range >> 20, self.max_storage_buffer_range);
        let _ = writeln!(s, "  max uniform-buffer range   {} KiB ({} bytes)", self.max_uniform_buffer_range >> 10, self.max_uniform_buffer_range);
        let _ = writeln!(s, "  max texel-buffer elements  {}", self.max_texel_buffer_elements);
        let _ = writeln!(s, "  max push constants         {} bytes", self.max_push_constants_size);
        let _ = writeln!(s, "  max workgroup invocations  {}", self.max_workgroup_invocations);
        let _ = writeln!(s, "  max workgroup size         {:?}", self.max_workgroup_size);
        let _ = writeln!(s, "  max workgroup count        {:?}", self.max_workgroup_count);
        let _ = writeln!(s, "  float32 atomic add         {}", yes_no(self.float32_atomic_add));
        let _ = writeln!(s, "  int64 atomics              {}", yes_no(self.int64_atomics));
        let _ = writeln!(s, "  shaderInt64                {}", yes_no(self.shader_int64));
        match self.timestamp_period_ns {
            Some(p) => {
                let _ = writeln!(s, "  timestamps                 yes ({p} ns per tick, {} valid bits)", self.timestamp_valid_bits);
            }
            None => {
                let _ = writeln!(s, "  timestamps                 no");
            }
        }
        let _ = writeln!(s, "  push descriptors           {}", yes_no(self.push_descriptors));
        let _ = writeln!(s, "  device UUID                {}", hex(&self.device_uuid));
        let _ = write!(s, "  driver UUID                {}", hex(&self.driver_uuid));
        s
    }
}

impl DeviceInfo {
    /// The first SPIR-V capability in `capabilities` that this device cannot run, by
    /// the name of the feature it needs.
    pub fn missing_feature(&self, capabilities: &[u32]) -> Option<&'static str> {
        let ops = self.subgroup_operations;
        capabilities.iter().find_map(|&cap| {
            let (present, name) = match cap {
                11 => (self.shader_int64, "shaderInt64"),
                12 => (self.int64_atomics, "shaderBufferInt64Atomics"),
                6033 => (self.float32_atomic_add, "shaderBufferFloat32AtomicAdd"),
                61 => (ops.contains(vk::SubgroupFeatureFlags::BASIC), "subgroup basic operations"),
                62 => (ops.contains(vk::SubgroupFeatureFlags::VOTE), "subgroup vote operations"),
                63 => (ops.contains(vk::SubgroupFeatureFlags::ARITHMETIC), "subgroup arithmetic operations"),
                64 => (ops.contains(vk::SubgroupFeatureFlags::BALLOT), "subgroup ballot operations"),
                65 => (ops.contains(vk::SubgroupFeatureFlags::SHUFFLE), "subgroup shuffle operations"),
                66 => (ops.contains(vk::SubgroupFeatureFlags::SHUFFLE_RELATIVE), "subgroup relative shuffles"),
                67 => (ops.contains(vk::SubgroupFeatureFlags::CLUSTERED), "subgroup clustered operations"),
                68 => (ops.contains(vk::SubgroupFeatureFlags::QUAD), "subgroup quad operations"),
                _ => (true, ""),
            };
            (!present).then_some(name)
        })
    }
}

/// Picks the device: `wanted` (an index or a case-insensitive name substring) if
/// given, else the most preferred usable device.
pub(crate) fn choose(devices: &[DeviceInfo], wanted: Option<&str>) -> Result<usize, String> {
    let candidates: Vec<usize> = match wanted.map(str::trim).filter(|w| !w.is_empty()) {
        Some(w) => match w.parse::<usize>() {
            Ok(i) => devices.iter().position(|d| d.index == i).into_iter().collect(),
            Err(_) => {
                let w = w.to_lowercase();
                (0..devices.len()).filter(|&i| devices[i].name.to_lowercase().contains(&w)).collect()
            }
        },
        None => (0..devices.len()).collect(),
    };
    candidates
        .into_iter()
        .filter(|&i| devices[i].usable())
        .min_by_key(|&i| (devices[i].preference(), devices[i].index))
        .ok_or_else(|| devices.iter().map(|d| format!("  {}\n", d.summary())).collect())
}

/// As [`choose`], where no device is named and this process is rank `local_rank` of
/// its job on this machine: the usable devices of the most preferred kind present (the
/// discrete GPUs, say, never the CPU beside them), one per local rank in turn, so that
/// ranks on a machine of several GPUs use one each.
pub(crate) fn choose_for_rank(devices: &[DeviceInfo], local_rank: usize) -> Result<usize, String> {
    let usable: Vec<usize> = (0..devices.len()).filter(|&i| devices[i].usable()).collect();
    let Some(best) = usable.iter().map(|&i| devices[i].preference()).min() else {
        return choose(devices, None);
    };
    let mut chosen: Vec<usize> = usable.into_iter().filter(|&i| devices[i].preference() == best).collect();
    chosen.sort_by_key(|&i| devices[i].index);
    Ok(chosen[local_rank % chosen.len()])
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn c_chars(chars: &[std::ffi::c_char]) -> String {
    let bytes: Vec<u8> = chars.iter().take_while(|&&c| c != 0).map(|&c| c as u8).collect();
    String::from_utf8_lossy(&bytes).into_owned()
}

fn subgroup_ops_names(flags: vk::SubgroupFeatureFlags) -> String {
    let names = [
        (vk::SubgroupFeatureFlags::BASIC, "basic"),
        (vk::SubgroupFeatureFlags::VOTE, "vote"),
        (vk::SubgroupFeatureFlags::ARITHMETIC, "arithmetic"),
        (vk::SubgroupFeatureFlags::BALLOT, "ballot"),
        (vk::SubgroupFeatureFlags::SHUFFLE, "shuffle"),
        (vk::SubgroupFeatureFlags::SHUFFLE_RELATIVE, "shuffle_relative"),
        (vk::SubgroupFeatureFlags::CLUSTERED, "clustered"),
        (vk::SubgroupFeatureFlags::QUAD, "quad"),
    ];
    let present: Vec<&str> = names.iter().filter(|(f, _)| flags.contains(*f)).map(|(_, n)| *n).collect();
    if present.is_empty() { "none".into() } else { present.join(", ") }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A lavapipe-like device (subgroup size 8, basic subgroup operations) for tests.
    pub(crate) fn device(index: usize, name: &str, device_type: vk::PhysicalDeviceType) -> DeviceInfo {
        DeviceInfo {
            index,
            name: name.into(),
            device_type,
            api_version: vk::make_api_version(0, 1, 3, 0),
            driver_name: String::new(),
            driver_info: String::new(),
            vendor_id: 0,
            device_id: 0,
            device_uuid: [0; 16],
            driver_uuid: [0; 16],
            compute_queue_family: Some(0),
            subgroup_size: 8,
            subgroup_operations: vk::SubgroupFeatureFlags::BASIC,
            max_shared_memory_bytes: 32768,
            max_storage_buffer_range: 1 << 27,
            max_uniform_buffer_range: 1 << 16,
            max_texel_buffer_elements: 1 << 27,
            max_push_constants_size: 128,
            max_workgroup_invocations: 1024,
            max_workgroup_size: [1024; 3],
            max_workgroup_count: [65535; 3],
            float32_atomic_add: false,
            int64_atomics: false,
            shader_int64: false,
            timestamp_period_ns: None,
            timestamp_valid_bits: 0,
            push_descriptors: false,
        }
    }

    #[test]
    fn prefers_discrete_then_integrated_then_cpu_and_honours_overrides() {
        let devices = vec![
            device(0, "llvmpipe (LLVM 15.0.6, 256 bits)", vk::PhysicalDeviceType::CPU),
            device(1, "Intel UHD", vk::PhysicalDeviceType::INTEGRATED_GPU),
            device(2, "NVIDIA H100", vk::PhysicalDeviceType::DISCRETE_GPU),
        ];
        assert_eq!(choose(&devices, None), Ok(2));
        assert_eq!(choose(&devices[..2], None), Ok(1));
        assert_eq!(choose(&devices, Some("0")), Ok(0));
        assert_eq!(choose(&devices, Some("LLVMpipe")), Ok(0));
        assert!(choose(&devices, Some("7")).is_err());
        let err = choose(&devices, Some("radeon")).unwrap_err();
        assert!(err.contains("NVIDIA H100"), "the error lists the devices seen: {err}");
    }

    #[test]
    fn local_ranks_take_the_preferred_devices_in_turn() {
        let devices = vec![
            device(0, "llvmpipe", vk::PhysicalDeviceType::CPU),
            device(1, "NVIDIA H100 a", vk::PhysicalDeviceType::DISCRETE_GPU),
            device(2, "NVIDIA H100 b", vk::PhysicalDeviceType::DISCRETE_GPU),
        ];
        let picks: Vec<usize> = (0..5).map(|r| choose_for_rank(&devices, r).unwrap()).collect();
        assert_eq!(picks, [1, 2, 1, 2, 1], "the GPUs in turn, never the CPU beside them");
        assert_eq!(choose_for_rank(&devices[..1], 3), Ok(0), "one device: every rank shares it");
        assert!(choose_for_rank(&[], 0).is_err());
    }

    #[test]
    fn kernels_needing_a_missing_feature_are_named() {
        let mut d = device(0, "gpu", vk::PhysicalDeviceType::DISCRETE_GPU);
        // Int64 (11) and Int64Atomics (12), as the 64-bit visibility kernel declares.
        assert_eq!(d.missing_feature(&[1, 11, 12]), Some("shaderInt64"));
        d.shader_int64 = true;
        assert_eq!(d.missing_feature(&[1, 11, 12]), Some("shaderBufferInt64Atomics"));
        d.int64_atomics = true;
        assert_eq!(d.missing_feature(&[1, 11, 12]), None);
        assert_eq!(d.missing_feature(&[65]), Some("subgroup shuffle operations"));
        assert_eq!(d.missing_feature(&[6033]), Some("shaderBufferFloat32AtomicAdd"));
    }

    #[test]
    fn rejects_devices_older_than_vulkan_1_2() {
        let mut old = device(0, "old", vk::PhysicalDeviceType::DISCRETE_GPU);
        old.api_version = vk::make_api_version(0, 1, 1, 0);
        let cpu = device(1, "cpu", vk::PhysicalDeviceType::CPU);
        assert_eq!(choose(&[old.clone(), cpu], None), Ok(1));
        assert!(choose(&[old], None).is_err());
    }
}
