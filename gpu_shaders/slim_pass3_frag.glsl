/* Pass 3: divide, normalize and shade (RENDERING.md "Pass 3" and
 * "Shading", as slim_addon/core/render/shading.py, whose constants arrive
 * as the SLIM_KEY_LIGHT ... SLIM_SHININESS defines). Outputs:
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
  if (mode == SLIM_SHADING_FLAT) {
    rgb = clamp(frame.base_color.rgb, 0.0, 1.0);
  }
  out_color = vec4(rgb, 1.0);
}
