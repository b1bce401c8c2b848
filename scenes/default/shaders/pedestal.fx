// Pedestal: an indoor blocker (the talk's "indoor blocker's shader": both of the floor's
// blocker materials, 0 outdoor and 1 indoor) and a receiver simulated with the full-scale
// statue, outdoor (2) and indoor (3), so that the two shadow each other; it also blocks the
// small-scale statue's simulations (4 outdoor, 5 indoor) and the banners' (14, 15).
/*PRT
Prt Receiver 2 SHOrder(6) Rays(1024) DiffuseCoef(cStone)
Prt Receiver 3 SHOrder(6) Rays(512) DiffuseCoef(cStone)
Prt Blocker 0 DiffuseCoef(cStone)
Prt Blocker 1 DiffuseCoef(cStone)
Prt Blocker 4
Prt Blocker 5
Prt Blocker 14
Prt Blocker 15
*/

float3 cStone <string UIWidget = "Color";> = {0.55, 0.52, 0.5};

float4 main(float4 prt : COLOR0) : COLOR { return prt; }
