//! Push structs checked against their kernels' push blocks at compile time.
//!
//! `build.rs` reflects each kernel's push-constant block member by member (name, byte
//! offset, size, the Rust type that mirrors it) into `kernels::layouts::KERNEL`. A push
//! struct declared with [`push_constants!`](crate::push_constants) is `#[repr(C)]` and
//! is compared with the block of every kernel it names in a constant expression, so a
//! member renamed, reordered, retyped, added or dropped on either side fails the build
//! with an error naming the kernel, the struct and the member.

/// One member of a push-constant block, or one field of the Rust struct that mirrors it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PushMember {
    pub name: &'static str,
    /// Byte offset from the start of the block.
    pub offset: u32,
    pub size: u32,
    /// The Rust type that mirrors it, as written (`u32`, `f32`, `[f32; 4]`).
    pub ty: &'static str,
}

/// What a field of a push struct stands for in the block: one member (a scalar or an
/// array), or, for a struct declared with `push_constants!` without kernels (a part
/// that several push structs start with), its members spliced in at the field's offset.
pub trait PushField {
    const PART: Option<&'static [PushMember]> = None;
}

impl PushField for u32 {}
impl PushField for i32 {}
impl PushField for f32 {}
impl<T: PushField, const N: usize> PushField for [T; N] {}

/// One field of a Rust push struct: `member` as declared, `part` where its type is a
/// part (see [`PushField`]).
#[derive(Debug, Clone, Copy)]
pub struct RustField {
    pub member: PushMember,
    pub part: Option<&'static [PushMember]>,
}

/// Panics (a compile error where evaluated in a constant) unless `fields`, the fields
/// of the struct `rust_name` of `rust_size` bytes (parts spliced in, fields whose name
/// starts with `_` taken for padding), are the members of `kernel`'s push block
/// (`push_size` bytes, `reflected`) in order: same names, offsets, sizes and types.
pub const fn expect_push_layout(kernel: &str, push_size: u32, reflected: &[PushMember], rust_name: &str, rust_size: usize, fields: &[RustField]) {
    let mut matched = 0;
    let mut f = 0;
    while f < fields.len() {
        let field = &fields[f];
        match field.part {
            Some(part) => {
                let mut m = 0;
                while m < part.len() {
                    let member = PushMember { offset: field.member.offset + part[m].offset, ..part[m] };
                    expect_member(kernel, reflected, rust_name, matched, &member);
                    matched += 1;
                    m += 1;
                }
            }
            None if field.member.name.as_bytes()[0] == b'_' => {}
            None => {
                expect_member(kernel, reflected, rust_name, matched, &field.member);
                matched += 1;
            }
        }
        f += 1;
    }
    if reflected.len() > matched {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": the shader's push block has member `", {}: reflected[matched].name, "`, which push struct ",
            {}: rust_name, " does not (it has ", matched, " members)"
        );
    }
    if rust_size != push_size as usize {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": push struct ", {}: rust_name, " is ", rust_size, " bytes; the shader's push block is ", push_size
        );
    }
}

/// Panics unless `got`, member `index` of the Rust struct, is the shader's member `index`.
const fn expect_member(kernel: &str, reflected: &[PushMember], rust_name: &str, index: usize, got: &PushMember) {
    if index >= reflected.len() {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": push struct ", {}: rust_name, " has member `", {}: got.name,
            "`, which the shader's push block does not (it has ", reflected.len(), " members)"
        );
    }
    let want = &reflected[index];
    if !str_eq(want.name, got.name) {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": push struct ", {}: rust_name, " has `", {}: got.name, "` as member ", index,
            "; the shader's push block has `", {}: want.name, "` there"
        );
    }
    if want.offset != got.offset {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": push struct ", {}: rust_name, " has member `", {}: got.name, "` at byte ", got.offset,
            "; the shader's push block at byte ", want.offset
        );
    }
    if want.size != got.size || !str_eq(want.ty, got.ty) {
        const_panic::concat_panic!(
            "kernel ", {}: kernel, ": push struct ", {}: rust_name, " has member `", {}: got.name, "` of type ", {}: got.ty, " (", got.size,
            " bytes); the shader's push block has ", {}: want.ty, " (", want.size, " bytes)"
        );
    }
}

/// `a == b` in a constant expression.
const fn str_eq(a: &str, b: &str) -> bool {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    let mut i = 0;
    while i < a.len() {
        if a[i] != b[i] {
            return false;
        }
        i += 1;
    }
    true
}

/// Declares a `#[repr(C)]` push-constant struct and checks it, at compile time, against
/// the push block of each kernel named after `for` (constants of `kernels::layouts`):
///
/// ```
/// mvrefine::push_constants! {
///     #[derive(Clone, Copy)]
///     struct ChunkSumPush for SUM_CHUNKS { total: u32, per_item: u32, chunks: u32 }
/// }
/// # let _ = ChunkSumPush { total: 1, per_item: 1, chunks: 1 };
/// ```
///
/// Without `for`, it declares a part: a struct that push structs hold as a field, its
/// members spliced into theirs ([`PushField`]). A struct whose members are in another
/// order than the shader's does not build:
///
/// ```compile_fail,E0080
/// mvrefine::push_constants! {
///     struct Swapped for SUM_CHUNKS { per_item: u32, total: u32, chunks: u32 }
/// }
/// ```
#[macro_export]
macro_rules! push_constants {
    // A part: its members, for the structs that hold it.
    (@check $name:ident [] $($field:ident : $ty:ty),*) => {
        impl $crate::kernels::layout::PushField for $name {
            const PART: Option<&'static [$crate::kernels::layout::PushMember]> = Some(&[$(
                $crate::push_constants!(@member $name $field $ty)
            ),*]);
        }
    };
    (@check $name:ident [$($kernel:ident)+] $($field:ident : $ty:ty),*) => {
        const _: () = {
            const FIELDS: &[$crate::kernels::layout::RustField] = &[$($crate::kernels::layout::RustField {
                member: $crate::push_constants!(@member $name $field $ty),
                part: <$ty as $crate::kernels::layout::PushField>::PART,
            }),*];
            $(
                let kernel = &$crate::kernels::layouts::$kernel;
                $crate::kernels::layout::expect_push_layout(
                    kernel.name,
                    kernel.push_constant_size,
                    kernel.push_members,
                    stringify!($name),
                    ::core::mem::size_of::<$name>(),
                    FIELDS,
                );
            )+
        };
    };
    (@member $name:ident $field:ident $ty:ty) => {
        $crate::kernels::layout::PushMember {
            name: stringify!($field),
            offset: ::core::mem::offset_of!($name, $field) as u32,
            size: ::core::mem::size_of::<$ty>() as u32,
            ty: stringify!($ty),
        }
    };
    (
        $(#[$attr:meta])*
        $vis:vis struct $name:ident $(for $($kernel:ident),+)? {
            $( $(#[$field_attr:meta])* $field_vis:vis $field:ident : $ty:ty ),* $(,)?
        }
    ) => {
        $(#[$attr])*
        #[repr(C)]
        $vis struct $name {
            $( $(#[$field_attr])* $field_vis $field : $ty ),*
        }

        $crate::push_constants!(@check $name [$($($kernel)+)?] $($field: $ty),*);
    };
}

#[cfg(test)]
mod tests {
    use super::{expect_push_layout, PushMember, RustField};

    const fn member(name: &'static str, offset: u32, ty: &'static str) -> PushMember {
        PushMember { name, offset, size: 4, ty }
    }

    const fn field(name: &'static str, offset: u32, ty: &'static str) -> RustField {
        RustField { member: member(name, offset, ty), part: None }
    }

    /// `sum_chunks`' block: `uint total; uint per_item; uint chunks;`.
    const SHADER: &[PushMember] = &[member("total", 0, "u32"), member("per_item", 4, "u32"), member("chunks", 8, "u32")];

    /// The message `expect_push_layout` fails with for `fields` (of `size` bytes), or None.
    fn failure(fields: &[RustField], size: usize) -> Option<String> {
        let fields = fields.to_vec();
        std::panic::catch_unwind(move || expect_push_layout("sum_chunks", 12, SHADER, "ChunkSumPush", size, &fields))
            .err()
            .map(|e| e.downcast_ref::<String>().cloned().or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string())).unwrap_or_default())
    }

    fn fails_with(fields: &[RustField], size: usize, message: &str) {
        assert_eq!(failure(fields, size).as_deref(), Some(message));
    }

    #[test]
    fn the_shaders_layout_passes_also_through_a_part_and_padding_counts_in_the_size() {
        let fields = [field("total", 0, "u32"), field("per_item", 4, "u32"), field("chunks", 8, "u32")];
        assert_eq!(failure(&fields, 12), None);
        const PART: &[PushMember] = &[member("per_item", 0, "u32"), member("chunks", 4, "u32")];
        let with_part = [field("total", 0, "u32"), RustField { member: PushMember { size: 8, ..member("counts", 4, "Counts") }, part: Some(PART) }];
        assert_eq!(failure(&with_part, 12), None);
        let padded = [fields[0], fields[1], fields[2], field("_padding", 12, "u32")];
        fails_with(&padded, 16, "kernel sum_chunks: push struct ChunkSumPush is 16 bytes; the shader's push block is 12");
    }

    #[test]
    fn two_members_swapped_fail_naming_kernel_struct_and_member() {
        let swapped = [field("per_item", 0, "u32"), field("total", 4, "u32"), field("chunks", 8, "u32")];
        fails_with(&swapped, 12, "kernel sum_chunks: push struct ChunkSumPush has `per_item` as member 0; the shader's push block has `total` there");
    }

    #[test]
    fn a_retyped_missing_or_extra_member_fails() {
        let retyped = [field("total", 0, "u32"), field("per_item", 4, "f32"), field("chunks", 8, "u32")];
        fails_with(&retyped, 12, "kernel sum_chunks: push struct ChunkSumPush has member `per_item` of type f32 (4 bytes); the shader's push block has u32 (4 bytes)");
        fails_with(&[field("total", 0, "u32"), field("per_item", 4, "u32")], 8, "kernel sum_chunks: the shader's push block has member `chunks`, which push struct ChunkSumPush does not (it has 2 members)");
        let extra = [field("total", 0, "u32"), field("per_item", 4, "u32"), field("chunks", 8, "u32"), field("more", 12, "u32")];
        fails_with(&extra, 16, "kernel sum_chunks: push struct ChunkSumPush has member `more`, which the shader's push block does not (it has 3 members)");
    }
}
