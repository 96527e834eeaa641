/* Pass 3: divide, normalize and shade (RENDERING.md "Pass 3" and
 * "Shading", as slim_addon/core/render/shading.py, whose constants arrive
 * as the SLIM_KEY_LIGHT ... SLIM_SHININESS defines; "solid" as
 * core/render/solid_light.py, SLIM_SOLID_*). Outputs:
 *   out_color  = shaded RGBA, alpha 1 on hits, 0 elsewhere
 *   out_geom   = (position relative to the anchor, depth) on hits, 0 elsewhere
 *   out_normal = (unit normal on hits else 0, weight sum W everywhere)
 * into targets that cover the frame's rectangle frame.rect of the region:
 * texel (0, 0) is the region's pixel frame.rect.xy. */

vec3 shade_studio(vec3 n_model, vec2 ndc)
{
  vec3 n = normalize(vec3(dot(frame.normal_row0.xyz, n_model), dot(frame.normal_row1.xyz, n_model),
                          dot(frame.normal_row2.xyz, n_model)));
  vec3 v = -normalize(frame.cam_dir0.xyz + ndc.x * frame.cam_dirx.xyz + ndc.y * frame.cam_diry.xyz);
  if (dot(n, v) < 0.0) {
    n = -n; /* two-sided lighting */
  }
  float diffuse = SLIM_KEY_STRENGTH * max(dot(n, SLIM_KEY_LIGHT), 0.0) +
                  SLIM_FILL_STRENGTH * max(dot(n, SLIM_FILL_LIGHT), 0.0);
  vec3 half_vec = SLIM_KEY_LIGHT + v;
  float half_len = length(half_vec);
  half_vec = half_len > 0.0 ? half_vec / half_len : half_vec;
  float specular = SLIM_SPECULAR_STRENGTH * pow(max(dot(n, half_vec), 0.0), SLIM_SHININESS);
  return clamp(frame.base_color.rgb * (SLIM_AMBIENT + diffuse) + specular, 0.0, 1.0);
}

/* Blender's Studio lighting, line by line as core/render/solid_light.py's
 * shade_solid (Workbench's get_world_lighting, its reciprocal estimate
 * included). n, eye: unit camera-space normal and vector towards the eye. */
vec4 fast_reciprocal(vec4 v)
{
  return intBitsToFloat(SLIM_SOLID_RCP_MAGIC - floatBitsToInt(v));
}

vec4 wrapped_lighting(vec4 nl, vec4 w)
{
  vec4 w1 = w + 1.0;
  return clamp((nl + w) * fast_reciprocal(w1 * w1), 0.0, 1.0);
}

vec3 shade_solid(vec3 n_model, vec2 ndc)
{
  vec3 n = normalize(vec3(dot(frame.normal_row0.xyz, n_model), dot(frame.normal_row1.xyz, n_model),
                          dot(frame.normal_row2.xyz, n_model)));
  vec3 eye = -normalize(frame.cam_dir0.xyz + ndc.x * frame.cam_dirx.xyz + ndc.y * frame.cam_diry.xyz);
  float n_dot_eye = dot(n, eye);
  if (n_dot_eye < 0.0) {
    n = -n; /* two-sided lighting */
    n_dot_eye = -n_dot_eye;
  }
  vec3 base = frame.base_color.rgb;
  float roughness = frame.solid_material.x, metallic = frame.solid_material.y;
  vec3 l0 = frame.solid_light0.xyz, l1 = frame.solid_light1.xyz;
  vec3 l2 = frame.solid_light2.xyz, l3 = frame.solid_light3.xyz;
  vec4 wrap = vec4(frame.solid_light0.w, frame.solid_light1.w, frame.solid_light2.w, frame.solid_light3.w);
  vec4 diff_nl = vec4(dot(l0, n), dot(l1, n), dot(l2, n), dot(l3, n));
  vec4 diff = wrapped_lighting(diff_nl, wrap);
  vec3 diffuse_light = frame.solid_ambient.rgb + diff.x * frame.solid_diffuse0.rgb + diff.y * frame.solid_diffuse1.rgb +
                       diff.z * frame.solid_diffuse2.rgb + diff.w * frame.solid_diffuse3.rgb;
  vec3 diffuse_color = base;
  vec3 specular_color = vec3(0.0);
  vec3 specular_light = vec3(0.0);
  if (frame.solid_ambient.w > 0.5) {
    diffuse_color = base * (1.0 - metallic);
    specular_color = SLIM_SOLID_DIELECTRIC * (1.0 - metallic) + base * metallic;
    vec3 reflected = 2.0 * n_dot_eye * n - eye; /* -reflect(I, N) */
    vec4 spec_angle = clamp(vec4(dot(normalize(l0 + eye), n), dot(normalize(l1 + eye), n),
                                 dot(normalize(l2 + eye), n), dot(normalize(l3 + eye), n)), 0.0, 1.0);
    vec4 spec_nl = clamp(diff_nl, 0.0, 1.0);
    vec4 gloss = (1.0 - roughness) * (1.0 - wrap);
    vec4 shininess = exp2(SLIM_SOLID_GLOSS_SCALE * gloss + SLIM_SOLID_GLOSS_BIAS);
    vec4 blinn = pow(spec_angle, shininess) * spec_nl * (shininess * SLIM_SOLID_BLINN + 1.0);
    vec4 wrap_nl = vec4(dot(l0, reflected), dot(l1, reflected), dot(l2, reflected), dot(l3, reflected));
    vec4 env = wrapped_lighting(wrap_nl, wrap + (1.0 - wrap) * roughness);
    vec4 lobe = blinn + (env - blinn) * (wrap * wrap);
    specular_light = frame.solid_ambient.rgb + lobe.x * frame.solid_specular0.rgb +
                     lobe.y * frame.solid_specular1.rgb + lobe.z * frame.solid_specular2.rgb +
                     lobe.w * frame.solid_specular3.rgb;
    float fresnel = exp2(SLIM_SOLID_FRESNEL * clamp(n_dot_eye, 0.0, 1.0)) * (1.0 - roughness);
    specular_color = specular_color + (1.0 - specular_color) * fresnel;
    specular_light *= specular_color;
  }
  float spec_energy = (specular_color.r + specular_color.g + specular_color.b) * SLIM_SOLID_SPEC_ENERGY;
  return diffuse_light * diffuse_color * (1.0 - spec_energy) + specular_light;
}

void main()
{
  vec2 frag = gl_FragCoord.xy + frame.rect.xy; /* pixel centre in the region */
  ivec2 px = ivec2(frag);
  if (!(texelFetch(t_hat_tex, px, 0).r > 0.0)) {
    /* no pass-1 hit (t-hat keeps its cleared 0): nothing to shade */
    out_color = vec4(0.0);
    out_geom = vec4(0.0);
    out_normal = vec4(0.0);
    return;
  }
  vec4 sum_n = texelFetch(sum_n_tex, px, 0);
  float weight = sum_n.w;
  float n_len = length(sum_n.xyz);
  if (!(weight > 0.0) || !(n_len > 0.0)) {
    out_color = vec4(0.0);
    out_geom = vec4(0.0);
    out_normal = vec4(0.0, 0.0, 0.0, weight);
    return;
  }
  vec3 normal = sum_n.xyz / n_len;
  vec2 ndc = frag * (2.0 / frame.viewport.xy) - 1.0;
  vec3 origin = frame.ray_org0.xyz + ndc.x * frame.ray_orgx.xyz + ndc.y * frame.ray_orgy.xyz;
  vec3 dir = normalize(frame.ray_dir0.xyz + ndc.x * frame.ray_dirx.xyz + ndc.y * frame.ray_diry.xyz);
  /* position - o, o the pixel's ray start at depth clip.z */
  vec3 rel = (texelFetch(sum_t_tex, px, 0).r / weight) * dir;
  out_geom = vec4(origin + rel, frame.clip.z + dot(frame.depth_row.xyz, rel));
  out_normal = vec4(normal, weight);
  int mode = int(frame.shading.x); /* SHADING_MODES.index, gpu/frame.py */
  vec3 rgb = vec3(0.0);
  if (mode == SLIM_SHADING_NORMAL) {
    rgb = clamp(0.5 + 0.5 * normal, 0.0, 1.0);
  }
  if (mode == SLIM_SHADING_STUDIO) {
    rgb = shade_studio(normal, ndc);
  }
  if (mode == SLIM_SHADING_SOLID) {
    rgb = shade_solid(normal, ndc);
  }
  if (mode == SLIM_SHADING_FLAT) {
    rgb = clamp(frame.base_color.rgb, 0.0, 1.0);
  }
  out_color = vec4(rgb, 1.0);
}
