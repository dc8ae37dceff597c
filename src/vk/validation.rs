//! The Khronos validation layer (with synchronization validation) and the messenger
//! that routes its messages to the log. Warnings and errors of the validation kind are
//! also kept, per context, so that a test can fail on the message its own work caused.

use ash::vk;
use std::ffi::{c_void, CStr};
use std::sync::Mutex;

pub const LAYER_NAME: &CStr = c"VK_LAYER_KHRONOS_validation";

/// Where the messenger puts the messages of one context.
#[derive(Default)]
pub struct ValidationSink {
    messages: Mutex<Vec<String>>,
}

impl ValidationSink {
    pub fn take(&self) -> Vec<String> {
        self.messages.lock().map(|mut m| std::mem::take(&mut *m)).unwrap_or_default()
    }

    fn push(&self, message: String) {
        if let Ok(mut m) = self.messages.lock() {
            m.push(message);
        }
    }
}

/// The messenger: debug-utils loader, the handle, and the boxed sink whose address the
/// driver holds as user data (so it must stay put until the messenger is destroyed).
pub struct Messenger {
    pub loader: ash::ext::debug_utils::Instance,
    pub handle: vk::DebugUtilsMessengerEXT,
    pub sink: Box<ValidationSink>,
}

impl Messenger {
    pub fn create_info(sink: &ValidationSink) -> vk::DebugUtilsMessengerCreateInfoEXT<'static> {
        vk::DebugUtilsMessengerCreateInfoEXT::default()
            .message_severity(
                vk::DebugUtilsMessageSeverityFlagsEXT::ERROR
                    | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING
                    | vk::DebugUtilsMessageSeverityFlagsEXT::INFO,
            )
            .message_type(
                vk::DebugUtilsMessageTypeFlagsEXT::GENERAL
                    | vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION
                    | vk::DebugUtilsMessageTypeFlagsEXT::PERFORMANCE,
            )
            .pfn_user_callback(Some(on_message))
            .user_data(sink as *const ValidationSink as *mut c_void)
    }

    pub fn destroy(&self) {
        // SAFETY: the handle was created by this loader and is destroyed once, before
        // the instance; the sink outlives it because it is dropped after this.
        unsafe { self.loader.destroy_debug_utils_messenger(self.handle, None) };
    }
}

unsafe extern "system" fn on_message(
    severity: vk::DebugUtilsMessageSeverityFlagsEXT,
    kind: vk::DebugUtilsMessageTypeFlagsEXT,
    data: *const vk::DebugUtilsMessengerCallbackDataEXT<'_>,
    user_data: *mut c_void,
) -> vk::Bool32 {
    // SAFETY: the layer passes a valid callback struct for the duration of the call,
    // and `user_data` is the `ValidationSink` boxed in `Messenger`.
    let text = unsafe {
        data.as_ref()
            .and_then(|d| d.message_as_c_str())
            .map(|m| m.to_string_lossy().into_owned())
            .unwrap_or_default()
    };
    let counts = kind.contains(vk::DebugUtilsMessageTypeFlagsEXT::VALIDATION)
        && severity.intersects(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR | vk::DebugUtilsMessageSeverityFlagsEXT::WARNING);
    if severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::ERROR) {
        log::error!("vulkan: {text}");
    } else if severity.contains(vk::DebugUtilsMessageSeverityFlagsEXT::WARNING) {
        log::warn!("vulkan: {text}");
    } else {
        log::debug!("vulkan: {text}");
    }
    if counts {
        if let Some(sink) = unsafe { (user_data as *const ValidationSink).as_ref() } {
            sink.push(text);
        }
    }
    vk::FALSE
}

#[cfg(test)]
mod tests {
    use crate::vk::{CacheDir, Context, Options};
    use ash::vk;

    #[test]
    fn an_invalid_call_is_caught_and_attributed_to_its_context() {
        let options = Options { validate: true, cache_dir: CacheDir::Disabled, ..Options::from_env() };
        let ctx = Context::with_options(options).expect("context");
        let clean = Context::with_options(Options { validate: true, cache_dir: CacheDir::Disabled, ..Options::from_env() }).expect("context");
        assert!(ctx.take_validation_messages().is_empty());
        // A buffer of size 0 violates VUID-VkBufferCreateInfo-size-00912.
        let info = vk::BufferCreateInfo::default().size(0).usage(vk::BufferUsageFlags::STORAGE_BUFFER);
        let device = &ctx.shared.device;
        // SAFETY: deliberately invalid, to provoke the layer; the buffer is destroyed if created.
        if let Ok(b) = unsafe { device.create_buffer(&info, None) } {
            unsafe { device.destroy_buffer(b, None) };
        }
        let messages = ctx.take_validation_messages();
        assert!(messages.iter().any(|m| m.contains("size")), "{messages:?}");
        assert!(clean.take_validation_messages().is_empty(), "another context's sink stays clean");
    }
}
