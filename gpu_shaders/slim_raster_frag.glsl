/* The raster limit (bench only): the same quads, targets, blend and depth
 * state as passes 1 and 2 with (almost) nothing computed per fragment.
 * Pass 1 writes, like the real one, a depth of its own into its depth
 * buffer under LESS (here the depth of the ray's point closest to the node
 * centre, so nearer nodes win as they do there); pass 2 is depth-tested
 * against the real pass 1's buffer of the same frame (gpu_renderer.py), so
 * it keeps exactly the fragments the real pass 2 keeps. */

void main()
{
#if SLIM_PASS == 1
  float t_centre = -v_radius * dot(v_org, normalize(v_dir));
  gl_FragDepth = clamp(t_centre * dot(frame.depth_row.xyz, normalize(v_dir)) * frame.clip.w, 0.0, 1.0);
  out_t_hat = v_radius;
#else
  out_sum_n = vec4(v_org, 1.0);
  out_sum_t = v_dir.x;
#endif
}
