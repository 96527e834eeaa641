/* A full-screen quad (passes 3 and the viewport composite). */

void main()
{
  v_uv = corner;
  gl_Position = vec4(2.0 * corner - 1.0, 1.0, 1.0); /* at the far end of the depth range */
}
