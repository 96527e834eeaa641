/* A screen quad (passes 3 and the viewport composite): the whole target,
 * or with SLIM_SCREEN_RECT 1 (the composite) only the frame's rectangle
 * frame.rect of the bound framebuffer. */

void main()
{
#if SLIM_SCREEN_RECT
  v_uv = (frame.rect.xy + corner * frame.rect.zw) / frame.viewport.xy;
#else
  v_uv = corner;
#endif
  gl_Position = vec4(2.0 * v_uv - 1.0, 1.0, 1.0); /* at the far end of the depth range */
}
