"""GLSL 3.30 shaders of `model.data.render`: the shaded body and the background texture.

The body's vertices come in the mesh frame and are moved into the camera frame by uniforms
(``rotation``, ``translation``), so one upload serves every view of a body. The background is
one full-screen triangle sampling a texture; it writes alpha 0 so the read-back alpha is the
body's coverage.
"""

BODY_VERTEX = """
#version 330
uniform mat3 rotation;
uniform vec3 translation;
uniform mat4 projection;
in vec3 in_position;
in vec3 in_normal;
in vec3 in_color;
out vec3 v_position;
out vec3 v_normal;
out vec3 v_color;
void main() {
    vec3 p = rotation * in_position + translation;
    v_position = p;
    v_normal = rotation * in_normal;
    v_color = in_color;
    gl_Position = projection * vec4(p, 1.0);
}
"""

# Blinn-Phong with one directional light; normals are turned towards the viewer, so the
# shading does not depend on triangle winding (the y flip in `projection` reverses it).
BODY_FRAGMENT = """
#version 330
uniform vec3 light_direction;
uniform vec3 light_color;
uniform float ambient;
uniform float diffuse;
uniform float specular;
uniform float shininess;
in vec3 v_position;
in vec3 v_normal;
in vec3 v_color;
out vec4 f_color;
void main() {
    vec3 n = normalize(v_normal);
    vec3 to_eye = normalize(-v_position);
    if (dot(n, to_eye) < 0.0) n = -n;
    float lambert = max(dot(n, light_direction), 0.0);
    vec3 halfway = normalize(light_direction + to_eye);
    float highlight = pow(max(dot(n, halfway), 0.0), shininess);
    vec3 c = v_color * (ambient + diffuse * lambert * light_color)
        + specular * highlight * light_color;
    f_color = vec4(clamp(c, 0.0, 1.0), 1.0);
}
"""

BACKGROUND_VERTEX = """
#version 330
out vec2 v_uv;
void main() {
    vec2 p = vec2(float((gl_VertexID & 1) << 2) - 1.0, float((gl_VertexID & 2) << 1) - 1.0);
    v_uv = (p + 1.0) * 0.5;
    gl_Position = vec4(p, 0.0, 1.0);
}
"""

BACKGROUND_FRAGMENT = """
#version 330
uniform sampler2D background;
in vec2 v_uv;
out vec4 f_color;
void main() {
    f_color = vec4(texture(background, v_uv).rgb, 0.0);
}
"""
