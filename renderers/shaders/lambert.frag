#version 330 core
// Replaces pyrender's PBR mesh.frag for the lit pass: Lambert diffuse from directional lights plus
// ambient, times base colour and vertex colour, then gamma 2.2 (like pyrender). On llvmpipe the PBR
// shader costs ~3x a flat one per pixel; this is nearly as cheap as flat. pyrender's uniforms that
// are not declared here (point/spot lights, metallic, roughness, cam_pos) are skipped by pyrender.

struct DirectionalLight {
    vec3 color;
    float intensity;
    vec3 direction;
};

struct Material {
    vec3 emissive_factor;
    vec4 base_color_factor;
};

uniform Material material;
uniform DirectionalLight directional_lights[MAX_DIRECTIONAL_LIGHTS];
uniform int n_directional_lights;
uniform vec3 ambient_light;

in vec3 frag_position;
#ifdef NORMAL_LOC
in vec3 frag_normal;
#endif
#ifdef COLOR_0_LOC
in vec4 color_multiplier;
#endif

out vec4 frag_color;

void main()
{
    vec3 light = ambient_light;
#ifdef NORMAL_LOC
    vec3 n = normalize(frag_normal);
    for (int i = 0; i < n_directional_lights; i++) {
        float nl = max(dot(n, -directional_lights[i].direction), 0.0);
        // 1/pi: the same diffuse level as pyrender's PBR shader for the same light intensity.
        light += directional_lights[i].color * directional_lights[i].intensity * nl * 0.31830989;
    }
#else
    light += vec3(1.0);
#endif
    vec4 base = material.base_color_factor;
#ifdef COLOR_0_LOC
    base *= color_multiplier;
#endif
    vec3 color = base.rgb * light + material.emissive_factor;
    frag_color = clamp(vec4(pow(color, vec3(1.0 / 2.2)), base.a), 0.0, 1.0);
}
