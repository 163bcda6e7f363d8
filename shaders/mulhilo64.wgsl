// The 64-bit product a·b as (hi, lo) with one native 64-bit multiply, on devices with
// SHADER_INT64 (most Vulkan drivers, lavapipe and NVIDIA included); mulhilo32.wgsl otherwise.
fn mulhilo(a: u32, b: u32) -> vec2<u32> {
    let p = u64(a) * u64(b);
    return vec2<u32>(u32(p >> 32u), u32(p));
}
