// Statue: per-channel transfer of a marble-coloured knot with strong self-shadowing.
/*PRT
PrtReceiver2 SHOrder(6) Rays(1024) Spectral(1) DiffuseCoef(cMarble)
PrtBlocker0
*/

float3 cMarble : DIFFUSE <string UIWidget = "Color";> = {0.83, 0.79, 0.75};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
