// copy.comp: plain buffer copy, the bandwidth baseline of bench/sat_throughput.py (the scan
// kernels are reported as a multiple of this).  Host: satbake/backends/gl.py (copy_on_device).
//
// Bindings (std430): 0 readonly uint src[], 1 writeonly uint dst[] (32-bit words).
// Uniforms: u_words (words to copy), u_src_base / u_dst_base (word offsets into the ranges).
// Dispatch geometry: (ceil(u_words / (COPY_THREADS * COPY_ITEMS)), 1, 1); each invocation copies
//   COPY_ITEMS words strided by the group size, so a group's accesses are consecutive.
// Precision: bit copy.

#version 430

layout(local_size_x = COPY_THREADS) in;

layout(std430, binding = 0) readonly restrict buffer Src { uint src[]; };
layout(std430, binding = 1) writeonly restrict buffer Dst { uint dst[]; };

uniform uint u_words;
uniform uint u_src_base;
uniform uint u_dst_base;

void main() {
    const uint base = gl_WorkGroupID.x * COPY_THREADS * COPY_ITEMS + gl_LocalInvocationID.x;
    for (uint i = 0u; i < COPY_ITEMS; ++i) {
        const uint at = base + i * COPY_THREADS;
        if (at < u_words) dst[u_dst_base + at] = src[u_src_base + at];
    }
}
