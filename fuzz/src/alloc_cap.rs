//! A global allocator that refuses any single allocation over [`CAP`] bytes, so an input that
//! makes a reader reserve memory it never needs (a header's count taken on trust) aborts with
//! "memory allocation of N bytes failed" instead of passing unnoticed: without a sanitizer
//! libFuzzer cannot see allocation sizes, and Linux hands out untouched gigabytes lazily.
//! Installed by the fuzz targets (`fuzz/src/lib.rs`) and by the stable replay tests
//! (`#[path]`), so both judge an input the same way.

use std::alloc::{GlobalAlloc, Layout, System};

/// The largest single allocation allowed (512 MiB): far above what any input within the
/// targets' `-max_len` legitimately needs (the image target's own decode limit is 48 MiB).
pub const CAP: usize = 512 << 20;

/// [`System`], refusing allocations over [`CAP`] (a null return, which Rust turns into an abort).
pub struct Capped;

// SAFETY: every call is forwarded to `System` unchanged, or refused with a null pointer, which
// `GlobalAlloc` allows for any request.
unsafe impl GlobalAlloc for Capped {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if layout.size() > CAP {
            return std::ptr::null_mut();
        }
        // SAFETY: the caller's contract for `layout` is passed on unchanged.
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if layout.size() > CAP {
            return std::ptr::null_mut();
        }
        // SAFETY: as in `alloc`.
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System` through this allocator with this `layout`.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if new_size > CAP {
            return std::ptr::null_mut();
        }
        // SAFETY: as in `dealloc`; a null return leaves the old block to the caller.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}
