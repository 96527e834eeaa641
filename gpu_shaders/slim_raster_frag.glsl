/* The raster limit (bench only): the same quads and targets as passes 1 and
 * 2 with nothing computed per fragment. */

void main()
{
#if SLIM_PASS == 1
  out_t_hat = v_radius;
#else
  out_sum_n = vec4(v_org, 1.0);
  out_sum_t = v_dir.x;
#endif
}
