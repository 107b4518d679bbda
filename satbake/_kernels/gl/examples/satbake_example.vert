#version 450
// satbake_example.vert: the vertex stage of the example material (satbake_example.frag).
// World-space position and normal out; `Transform` holds the model and view-projection matrices
// (column-major, as GLSL).
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;

layout(std140, binding = 1) uniform Transform {
    mat4 model;
    mat4 view_projection;
};

layout(location = 0) out vec3 v_position;
layout(location = 1) out vec3 v_normal;

void main() {
    vec4 world = model * vec4(a_position, 1.0);
    v_position = world.xyz;
    v_normal = mat3(model) * a_normal;
    gl_Position = view_projection * world;
}
