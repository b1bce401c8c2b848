// Statue: translucent marble (Jensen et al.'s measured coefficients, per mm), per channel, with
// strong self-shadowing. The same shader is used by the full-size statue (1.5 m) and by its
// small copy (18 cm): the scene's length scale (mm_per_unit) makes the small one visibly more
// translucent for the same coefficients, as the talk's statue animation shows.
/*PRT
PrtReceiver2 SHOrder(6) Rays(1024) Spectral(1) SSS(1) SSSMaterial(marble)
PrtBlocker0
*/

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
