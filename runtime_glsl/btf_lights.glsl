// btfcl runtime: lights of a light list, summed by the host around a model's call. Needs
// nothing; NumPy reference: btfcl/glsl/lights.py.
//
// A light is a vec4 `light` and a vec3 `intensity`: light.w = 1 a point light at light.xyz,
// light.w = 0 a directional light shining from direction light.xyz (world space);
// intensity its colour times its strength in linear RGB (a point light's radiant
// intensity, a directional light's irradiance on a surface facing it). A model returns
// reflected radiance per unit irradiance, the light's cosine included, so per light a host
// adds
//     btf_light_irradiance(light, intensity, p) * btf_MODEL(..., uv, view,
//         btf_to_local(frame, btf_light_direction(light, p)))
#ifndef BTF_LIGHTS_GLSL
#define BTF_LIGHTS_GLSL

// Unit world direction from surface point `position` towards the light.
vec3 btf_light_direction(vec4 light, vec3 position) {
    return normalize(light.w == 0.0 ? light.xyz : light.xyz - position);
}

// The irradiance the light gives a surface at `position` facing it: a point light's falls
// off with the squared distance, a directional light's is constant.
vec3 btf_light_irradiance(vec4 light, vec3 intensity, vec3 position) {
    vec3 to_light = light.xyz - position;
    return light.w == 0.0 ? intensity : intensity / dot(to_light, to_light);
}

#endif  // BTF_LIGHTS_GLSL
