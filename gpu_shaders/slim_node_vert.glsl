/* Passes 1 and 2 (and the raster-limit shader): one instanced quad per drawn
 * node, covering the exact screen-space bound of its support sphere, shrunk
 * to the bound of the zone of the support where the node's zero set can lie
 * (zone_rect).
 *
 * Defines (slim_addon/gpu/contract.py): SLIM_STRIDE (texels per node in
 * node_data), SLIM_TEXEL_* (which texel of a node holds what), SLIM_MAX_DEGREE
 * (1, 2, 3), SLIM_CULL (0/1: drop nodes whose surface faces away from every
 * ray through their support), SLIM_PASS (1 or 2: pass 2 puts the quad at the
 * nearest depth a contributing hit can have, for the early depth test). */

vec4 node_texel(ivec2 base, int i)
{
  return texelFetch(node_data, base + ivec2(i, 0), 0);
}

/* Range of k = a / (-z) over the disk (ca, cz; r) clipped to z <= -near
 * (Mara & McGuire 2013, as slim_addon/core/render/screen_bounds.py). */
vec2 perspective_axis(float ca, float cz, float r, float near)
{
  float l2 = ca * ca + cz * cz;
  float tt = l2 - r * r;
  float k_min = 1e30;
  float k_max = -1e30;
  if (tt > 0.0) {
    float t = sqrt(tt);
    for (int i = 0; i < 2; i++) {
      float sgn = (i == 0) ? 1.0 : -1.0;
      float ta = t * (t * ca - sgn * r * cz) / l2;
      float tz = t * (t * cz + sgn * r * ca) / l2;
      if (tz <= -near) {
        float k = ta / -tz;
        k_min = min(k_min, k);
        k_max = max(k_max, k);
      }
    }
  }
  float dz = cz + near;
  float chord2 = r * r - dz * dz;
  if (chord2 >= 0.0) {
    float half_chord = sqrt(chord2);
    k_min = min(k_min, (ca - half_chord) / near);
    k_max = max(k_max, (ca + half_chord) / near);
  }
  return vec2(k_min, k_max);
}

/* NDC rectangle (x0, y0, x1, y1) of the support sphere (c, r); false when
 * nothing of it lies between the near and far planes or on screen. */
bool sphere_ndc_bounds(vec3 c, float r, out vec4 rect, out float depth_c)
{
  vec4 ch = vec4(c, 1.0);
  depth_c = dot(frame.depth_row, ch);
  float extent = r * frame.gram.w; /* exact depth half-extent (also under non-uniform scale) */
  float near = frame.clip.x;
  rect = vec4(0.0);
  if (depth_c + extent < near || depth_c - extent > frame.clip.y) {
    return false;
  }
  if (depth_c - extent >= near) {
    /* Entirely in front: tangent lines x = X w of the projected quadric
     * (dual conic C* = (h h^T - r^2 R R^T), h = clip centre), expanded so
     * that nothing cancels: disc = r^2 (|hx R3 - hw R0|^2 - r^2 |R0 x R3|^2). */
    float hx = dot(frame.mvp_row0, ch);
    float hy = dot(frame.mvp_row1, ch);
    float hw = dot(frame.mvp_row3, ch);
    float r2 = r * r;
    float cww = hw * hw - r2 * frame.gram.x;
    vec3 vx = hx * frame.mvp_row3.xyz - hw * frame.mvp_row0.xyz;
    vec3 vy = hy * frame.mvp_row3.xyz - hw * frame.mvp_row1.xyz;
    float dx = sqrt(r2 * max(dot(vx, vx) - r2 * frame.bound_cross.x, 0.0));
    float dy = sqrt(r2 * max(dot(vy, vy) - r2 * frame.bound_cross.y, 0.0));
    float cxw = hx * hw - r2 * frame.gram.y;
    float cyw = hy * hw - r2 * frame.gram.z;
    rect = vec4(cxw - dx, cyw - dy, cxw + dx, cyw + dy) / cww;
  }
  else {
    /* Crosses the near plane: bound the part beyond it, using the view-space
     * sphere around the (possibly non-uniformly scaled) support. */
    float big_r = r * frame.bound_cross.z;
    vec3 cv = vec3(dot(frame.view_row0, ch), dot(frame.view_row1, ch), -depth_c);
    vec4 k;
    if (frame.eye.w > 0.5) {
      vec2 kx = perspective_axis(cv.x, cv.z, big_r, near);
      vec2 ky = perspective_axis(cv.y, cv.z, big_r, near);
      if (kx.x > kx.y || ky.x > ky.y) {
        return false;
      }
      k = vec4(frame.proj.x * kx - frame.proj.y, frame.proj.z * ky - frame.proj.w);
    }
    else {
      float beyond = max(near - depth_c, 0.0);
      float rr = sqrt(max(big_r * big_r - beyond * beyond, 0.0));
      k = vec4(frame.proj.x * (cv.x + vec2(-rr, rr)) + frame.proj.y,
               frame.proj.z * (cv.y + vec2(-rr, rr)) + frame.proj.w);
    }
    rect = vec4(min(k.x, k.y), min(k.z, k.w), max(k.x, k.y), max(k.z, k.w));
  }
  rect += vec4(-frame.viewport.zw, frame.viewport.zw);
  rect = clamp(rect, -1.01, 1.01);
  return rect.x < rect.z && rect.y < rect.w && rect.x < 1.0 && rect.z > -1.0 && rect.y < 1.0 &&
         rect.w > -1.0;
}


/* The zero set of g inside the support lies in the zone of the unit ball
 * between the planes k0 + b.u = +-vbound (|g - k0 - b.u| <= vbound there),
 * hence in a cylinder segment of axis b: its view-space box, projected,
 * shrinks `rect` (the support's exact bound) to where roots can be. Also
 * raises z_depth (the nearest depth of a contributing pass-2 hit). False
 * when the zone is empty (no root anywhere in the support). */
bool zone_rect(vec3 c, float r, vec4 lin, float vbound, inout vec4 rect, inout float z_depth)
{
  float bl = length(lin.yzw);
  float slack = vbound + 1e-4 * (abs(lin.x) + bl + vbound);
  if (!(bl > slack)) {
    return true; /* the zone is most of the ball: keep the sphere's bound */
  }
  vec3 axis = lin.yzw / bl;
  float lo = max((-lin.x - slack) / bl, -1.0);
  float hi = min((-lin.x + slack) / bl, 1.0);
  if (lo > hi) {
    return false;
  }
  float hmin = (lo <= 0.0 && hi >= 0.0) ? 0.0 : min(abs(lo), abs(hi));
  float rho = sqrt(max(1.0 - hmin * hmin, 0.0));
  float hh = 0.5 * (hi - lo);
  vec4 mid = vec4(c + (r * 0.5 * (lo + hi)) * axis, 1.0);
  /* Half extents along view x, y and depth of the cylinder segment. */
  vec3 rx = frame.view_row0.xyz, ry = frame.view_row1.xyz, rz = frame.depth_row.xyz;
  vec3 ra = vec3(dot(rx, axis), dot(ry, axis), dot(rz, axis));
  vec3 rl = vec3(dot(rx, rx), dot(ry, ry), dot(rz, rz));
  vec3 ext = r * (abs(ra) * hh + rho * sqrt(max(rl - ra * ra, 0.0)));
  vec3 ctr = vec3(dot(frame.view_row0, mid), dot(frame.view_row1, mid), dot(frame.depth_row, mid));
  vec3 bmin = ctr - ext * 1.0001;
  vec3 bmax = ctr + ext * 1.0001;
  if (bmin.z < frame.clip.x) {
    return true; /* crosses the near plane: the sphere's bound stands */
  }
  vec4 k;
  if (frame.eye.w > 0.5) {
    vec2 kx = vec2(min(bmin.x / bmin.z, bmin.x / bmax.z), max(bmax.x / bmin.z, bmax.x / bmax.z));
    vec2 ky = vec2(min(bmin.y / bmin.z, bmin.y / bmax.z), max(bmax.y / bmin.z, bmax.y / bmax.z));
    k = vec4(frame.proj.x * kx - frame.proj.y, frame.proj.z * ky - frame.proj.w);
  }
  else {
    k = vec4(frame.proj.x * vec2(bmin.x, bmax.x) + frame.proj.y, frame.proj.z * vec2(bmin.y, bmax.y) + frame.proj.w);
  }
  vec4 zone = vec4(min(k.x, k.y), min(k.z, k.w), max(k.x, k.y), max(k.z, k.w));
  zone += vec4(-frame.viewport.zw, frame.viewport.zw);
  rect = vec4(max(rect.xy, zone.xy), min(rect.zw, zone.zw));
  z_depth = max(z_depth, bmin.z - frame.counts.z * r * frame.gram.w);
  return rect.x < rect.z && rect.y < rect.w;
}

#if SLIM_CULL
/* True when grad g . d > 0 for every point of the support and every ray
 * direction through it: then no root can enter the solid (RENDERING.md
 * step 5 rejects them all), so the node is dropped before rasterization.
 * |grad g(u) - b| <= lip on the unit ball; b . d >= |b| cos(angle + cone). */
bool node_faces_away(vec3 c, float r, float lip)
{
  vec3 b = v_lin.yzw;
  float bl = length(b);
  if (bl <= lip) {
    return false;
  }
  vec3 axis;
  float sin_cone;
  if (frame.eye.w > 0.5) {
    vec3 e = (frame.eye.xyz - c) / r;
    float el = length(e);
    if (el <= 1.001) {
      return false; /* the eye is (nearly) inside the support */
    }
    axis = -e / el;
    sin_cone = 1.0 / el;
  }
  else {
    axis = normalize(frame.ray_dir0.xyz);
    sin_cone = 0.0;
  }
  float cos_a = dot(b, axis) / bl;
  float sin_a = sqrt(max(1.0 - cos_a * cos_a, 0.0));
  float cos_sum = cos_a * sqrt(1.0 - sin_cone * sin_cone) - sin_a * sin_cone;
  return bl * cos_sum > lip + 1e-3 * (bl + lip);
}
#endif

void main()
{
  /* Each instance draws SLIM_QUADS_PER_INSTANCE quads (llvmpipe pays about
   * a microsecond per instance); corner.z is the quad's slot in it. */
  int inst = gl_InstanceID * SLIM_QUADS_PER_INSTANCE + int(corner.z);
  if (inst >= int(frame.counts.w)) {
    gl_Position = vec4(-2.0, -2.0, 0.0, 1.0);
    v_radius = 1.0;
    v_lin = vec4(0.0);
    v_org = vec3(2.0);
    v_dir = vec3(1.0);
    return;
  }
  int index_width = int(frame.counts.y);
  int node = int(texelFetch(node_index, ivec2(inst % index_width, inst / index_width), 0).r);
  int per_row = int(frame.counts.x);
  ivec2 base = ivec2((node % per_row) * SLIM_STRIDE, node / per_row);

  vec4 sphere = node_texel(base, SLIM_TEXEL_SPHERE); /* centre - anchor, radius */
  v_lin = node_texel(base, SLIM_TEXEL_K0); /* 1 x y z */
  float lip = 0.0;
  float vbound = 0.0; /* |g(u) - k0 - b.u| <= vbound on the unit ball */
#if SLIM_MAX_DEGREE >= 2
  vec4 k4 = node_texel(base, SLIM_TEXEL_K4); /* xx yy zz xy */
  vec4 k8 = node_texel(base, SLIM_TEXEL_K8); /* yz zx xxx yyy */
  v_quad0 = vec4(k4.xyz, 0.5 * k4.w);
  v_quad1 = vec4(0.5 * k8.xy, k8.zw);
  lip = 2.0 * sqrt(dot(k4.xyz, k4.xyz) + 0.5 * (k4.w * k4.w + dot(k8.xy, k8.xy)));
  vbound = 0.5 * lip;
#endif
#if SLIM_MAX_DEGREE >= 3
  v_cubic0 = node_texel(base, SLIM_TEXEL_K12); /* zzz xxy xxz yyx */
  v_cubic1 = node_texel(base, SLIM_TEXEL_K16); /* yyz zzx zzy xyz */
  float cubic_abs = abs(k8.z) + abs(k8.w) + dot(abs(v_cubic0), vec4(1.0)) + dot(abs(v_cubic1), vec4(1.0));
  lip += 3.0 * cubic_abs;
  vbound += cubic_abs;
#endif

  vec3 c = sphere.xyz;
  float r = sphere.w;
  vec4 rect;
  float depth_c;
  bool visible = !outside_clip_region(c, r) && sphere_ndc_bounds(c, r, rect, depth_c);
  float z_depth = depth_c - (1.0 + frame.counts.z) * r * frame.gram.w;
  visible = visible && zone_rect(c, r, v_lin, vbound, rect, z_depth);
#if SLIM_CULL
  visible = visible && !node_faces_away(c, r, lip);
#endif
  if (!visible) {
    /* Every corner at the same point outside the clip volume: nothing drawn. */
    gl_Position = vec4(-2.0, -2.0, 0.0, 1.0);
    v_radius = 1.0;
    v_org = vec3(2.0);
    v_dir = vec3(1.0);
    return;
  }

  vec2 ndc = mix(rect.xy, rect.zw, corner.xy);
  float z = 0.0;
#if SLIM_PASS == 2
  /* Nearest depth of any hit of this node that can lie within kappa r of
   * p-hat: quads behind p-hat fail the depth test before shading. */
  float z01 = (z_depth - frame.clip.z) * frame.clip.w;
  z = clamp(2.0 * z01 - 1.0 - 1e-6, -1.0, 1.0);
#endif
  gl_Position = vec4(ndc, z, 1.0);
  vec3 org = frame.ray_org0.xyz + ndc.x * frame.ray_orgx.xyz + ndc.y * frame.ray_orgy.xyz;
  v_org = (org - c) / r;
  v_dir = frame.ray_dir0.xyz + ndc.x * frame.ray_dirx.xyz + ndc.y * frame.ray_diry.xyz;
  v_radius = r;
}
